"""What turns images or maps into descriptors: the backbones and their released weights, the CAE, NetVLAD,
and the rivals fitted on the same maps (pooling, PCA and its whitening, random projection)."""
