"""The FK and IK models: synthetic data, training, ONNX export, evaluation."""
