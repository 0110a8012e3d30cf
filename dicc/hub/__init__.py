"""Loading and saving models: checkpoints, the shipped (pretrained) names, resolving a
``--model`` spec into a ready model, and ONNX export."""
