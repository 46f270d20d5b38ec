"""Training of the ONNX ball detector from simulated frames (torch only in ``train`` and ``model``)."""
