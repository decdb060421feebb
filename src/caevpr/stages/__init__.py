"""The pipeline's stages, one module each beside its notebook: features, train, baselines, evaluate (split and report
are datasets.split and the report package). A stage module is imported by no module of the package."""
