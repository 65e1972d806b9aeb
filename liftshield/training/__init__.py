"""Training (torch lives here only): the multi-agent DQN trainer, checkpoints, ONNX export,
run reports and the results page. Importing this package does not import torch."""
