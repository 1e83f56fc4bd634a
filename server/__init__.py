"""Capture daemon: sources -> detection/tracking -> ONNX landmarks -> filters -> pose -> features -> publish."""
