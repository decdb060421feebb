"""The pipeline's stages (features, train, baselines, evaluate; one notebook each) and what they share:
params.yaml's model, the method registry, the descriptors a method computes, the configuration switch."""
