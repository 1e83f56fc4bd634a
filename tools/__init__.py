"""Model tools: render the synthetic dataset, train the landmark regressor, export ONNX, evaluate."""
