"""CNN definitions, ONNX export, the onnxruntime classifier and shipped model files."""
