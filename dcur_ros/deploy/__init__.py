"""Deploying what a run learned: its deterministic policy exported, and run without this project.

- `dcur_ros.deploy.policy` (torch): the deterministic policy of a run as an `nn.Module`
  (`load_policy`), and its export to ONNX or TorchScript with metadata (`export_policy`).
- `dcur_ros.deploy.runtime` (no torch at import): an exported ONNX file run with onnxruntime, a
  TorchScript file or a policy.pt run with torch, behind one `act(observation)` (`open_policy`).
  The policy node (`dcur_nodes.policy`) calls only this.

Importing this package imports neither, so the ONNX path never loads torch.
"""
