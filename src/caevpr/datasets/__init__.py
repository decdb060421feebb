"""What the places are: the data model (traversals, evaluation pairs, ground truth), one reader per dataset
format, the registry that opens what params.yaml names, the demo town, and the train/val/test split."""
