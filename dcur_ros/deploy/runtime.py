"""Running a deployed policy: one observation in, one action out, with onnxruntime or torch.

`open_policy(path, backend)` gives a `RuntimePolicy` for
- an exported ONNX file (`dcur export --format onnx`), run with onnxruntime. This path never
  imports torch, so a robot computer needs only numpy and onnxruntime;
- an exported TorchScript file (`dcur export --format torchscript`), run with `torch.jit`;
- a run's policy.pt (or its run directory), rebuilt with the project's own loader and run as
  the same module that `dcur export` would export (`dcur_ros.deploy.policy`).

Every backend computes in float32, as the policy was trained; `act` takes and returns float64
arrays. It does not clip: the caller clips to the bounds it was given (the policy node's
`action_low`/`action_high`, the policy's own bounds by default), in float64, as the agents' own
`act` does, so the torch backend's actions are exactly those of the run's test episodes.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from dcur_ros.deploy.metadata import (
    INPUT_NAME,
    OUTPUT_NAME,
    TORCHSCRIPT_METADATA,
    PolicyInfo,
    find_policy_file,
    info_from_metadata,
)
from dcur_ros.errors import DcurError, one_line

BACKENDS = ("auto", "onnx", "torch")


class RuntimePolicy(Protocol):
    info: PolicyInfo
    backend: str

    def act(self, observation: np.ndarray) -> np.ndarray:
        """The action (float64, unclipped) for one observation of `info.observation_dim` values."""
        ...


class OnnxPolicy:
    """An exported ONNX policy in an onnxruntime session (CPU)."""

    backend = "onnx"

    def __init__(self, path: Path, threads: int = 1) -> None:
        try:
            import onnxruntime as ort
        except ModuleNotFoundError:
            raise DcurError("the onnx backend needs onnxruntime: pip install 'dcur-ros[deploy]' "
                            "(or pip install onnxruntime)") from None
        options = ort.SessionOptions()
        # One observation at a time: threads only add hand-over latency beyond a core or two.
        options.intra_op_num_threads = max(1, int(threads))
        options.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(path), sess_options=options,
                                                providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises several types, with long texts
            raise DcurError(f"cannot load ONNX policy {path}: {one_line(exc)}") from None
        metadata = self.session.get_modelmeta().custom_metadata_map
        self.info = info_from_metadata(metadata, str(path))

    def act(self, observation: np.ndarray) -> np.ndarray:
        obs = np.asarray(observation, dtype=np.float32).reshape(1, -1)
        (action,) = self.session.run([OUTPUT_NAME], {INPUT_NAME: obs})
        return action[0].astype(np.float64)


class TorchPolicy:
    """A TorchScript export, or a run's policy.pt rebuilt as the module an export would hold."""

    backend = "torch"

    def __init__(self, path: Path, threads: int = 1) -> None:
        import torch

        torch.set_num_threads(max(1, int(threads)))
        self._torch = torch
        if is_torchscript(path):
            extra = {TORCHSCRIPT_METADATA: ""}
            try:
                self.module = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
            except Exception as exc:  # a damaged archive
                raise DcurError(f"cannot load TorchScript policy {path}: {one_line(exc)}") from None
            self.info = info_from_metadata(json.loads(extra[TORCHSCRIPT_METADATA]), str(path))
        else:
            from dcur_ros.deploy.policy import load_policy  # torch: the ONNX path never imports it

            loaded = load_policy(path)
            self.module = loaded.module
            self.info = info_from_metadata(loaded.metadata, str(path))

    def act(self, observation: np.ndarray) -> np.ndarray:
        torch = self._torch
        # A batch of one row computes bit for bit what the agent's own act computes on the
        # bare vector (same kernels), so the run's test episodes replay exactly.
        obs = torch.as_tensor(np.asarray(observation, dtype=np.float32).reshape(1, -1))
        with torch.no_grad():
            return self.module(obs)[0].numpy().astype(np.float64)


def is_torchscript(path: Path) -> bool:
    """Whether `path` is a TorchScript export of dcur (a zip archive with dcur's extra file).

    A policy.pt is a zip archive too (torch.save), but without `extra/dcur.json`.
    """
    path = Path(path)
    if not path.is_file() or not zipfile.is_zipfile(path):
        return False
    with zipfile.ZipFile(path) as archive:
        return any(name.endswith(f"/extra/{TORCHSCRIPT_METADATA}") for name in archive.namelist())


def choose_backend(path: Path, backend: str) -> str:
    """The backend that runs `path`: `backend` checked against the file, or chosen for `auto`."""
    if backend not in BACKENDS:
        raise DcurError(f"backend is one of {', '.join(BACKENDS)}, got {backend!r}")
    is_onnx = Path(path).suffix.lower() == ".onnx"
    if backend == "auto":
        return "onnx" if is_onnx else "torch"
    if backend == "onnx" and not is_onnx:
        raise DcurError(f"the onnx backend runs .onnx files; export {path} first: "
                        f"dcur export RUN_DIR --format onnx --out policy.onnx")
    if backend == "torch" and is_onnx:
        raise DcurError(f"{path} is an ONNX file: run it with the onnx backend")
    return backend


def open_policy(path: str | Path, backend: str = "auto", threads: int = 1) -> RuntimePolicy:
    """The policy at `path` (.onnx, TorchScript, policy.pt or run directory) ready to act."""
    path = find_policy_file(path)
    chosen = choose_backend(path, backend)
    if chosen == "onnx":
        return OnnxPolicy(path, threads)
    return TorchPolicy(path, threads)


def clip_bounds(info: PolicyInfo, low: Any, high: Any) -> tuple[np.ndarray, np.ndarray]:
    """The bounds to clip actions to: those given (None: the policy's own), checked against the policy."""
    low = np.asarray(info.action_low if low is None else low, dtype=np.float64)
    high = np.asarray(info.action_high if high is None else high, dtype=np.float64)
    for name, bound in (("action_low", low), ("action_high", high)):
        if bound.shape != (info.action_dim,):
            raise DcurError(f"{name} has {bound.size} values; the policy's actions have {info.action_dim}")
        if not np.all(np.isfinite(bound)):
            raise DcurError(f"{name} must be finite, got {bound.tolist()}")
    if np.any(low > high):
        raise DcurError(f"action_low {low.tolist()} exceeds action_high {high.tolist()}")
    return low, high


class InvalidObservation(DcurError, ValueError):
    """An observation of the wrong size, or not finite: the controller refuses it."""


class Controller:
    """A deployed policy with its clip bounds: what the policy node does with each observation.

    `act` checks the observation (size, finite), acts, and clips the action to [low, high] in
    float64; a bad observation raises `InvalidObservation` and changes nothing.
    """

    def __init__(self, policy: RuntimePolicy, low: Any = None, high: Any = None) -> None:
        self.policy = policy
        self.info = policy.info
        self.low, self.high = clip_bounds(policy.info, low, high)

    def act(self, observation: Any) -> np.ndarray:
        obs = np.asarray(observation, dtype=np.float64).ravel()
        if obs.shape[0] != self.info.observation_dim:
            info = self.info
            raise InvalidObservation(f"observation has {obs.shape[0]} values; the policy ({info.algo} on "
                                     f"{info.env_id}) needs {info.observation_dim}")
        if not np.all(np.isfinite(obs)):
            raise InvalidObservation(f"observation is not finite: {obs.tolist()}")
        return np.clip(self.policy.act(obs), self.low, self.high)

    def describe(self) -> str:
        info = self.info
        return (f"{self.policy.backend} backend, {info.algo} on {info.env_id}: observation "
                f"{info.observation_dim} -> action {info.action_dim}, clipped to "
                f"[{self.low.tolist()}, {self.high.tolist()}]")
