"""caevpr: a reproduction of CAE-VPR (condition-invariant, compact place descriptors by convolutional autoencoder)."""

__version__ = "0.1.0"
