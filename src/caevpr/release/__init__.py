"""What leaves the pipeline: a trained model as a compact folder with its card, the image describer and its
descriptor files, the ONNX export, and a finished run published into docs/results/."""
