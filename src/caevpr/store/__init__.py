"""What the stages keep on disk between them: the feature store of backbone maps, the extraction that fills
it, the map sets read from it, and a trained CAE's checkpoint files."""
