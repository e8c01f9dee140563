"""The deterministic policy of a run as one torch module, and its export to ONNX or TorchScript.

`load_policy(RUN_DIR or policy.pt)` rebuilds the agent with the project's one loader
(`dcur_ros.results.policy_file.load_policy`, so a change of the policy.pt format flows through)
and wraps the networks that act (an agent of one member: its networks take a leading member
axis of 1). Every module maps float32 observations [batch, obs_dim] to float32 actions
[batch, act_dim]. Each algorithm's agent says what its deterministic policy is (`policy`, `describe_policy`
in `dcur_ros.algos`): TD3's actor, SAC's mean action, BCQ's action selection over latents
drawn once from `latent_seed` and held in the graph, so every export is a function of the
observation alone, the same in torch, TorchScript and onnxruntime.

No module clips to the action bounds beyond what its network does (tanh, BCQ's clamp); the
runner clips (`dcur_ros.deploy.runtime`).
"""

from __future__ import annotations

import hashlib
import json
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from dcur_ros import __version__
from dcur_ros.algos.nets import freeze
from dcur_ros.deploy.metadata import (
    FORMAT_VERSION,
    INPUT_NAME,
    OUTPUT_NAME,
    TORCHSCRIPT_METADATA,
    find_policy_file,
)
from dcur_ros.errors import DcurError, one_line
from dcur_ros.provenance import spec_provenance
from dcur_ros.results.policy_file import load_policy as load_saved_policy
from dcur_ros.results.runlog import CONFIG_FILE
from dcur_ros.transitions import EnvSpec

FORMATS = ("onnx", "torchscript")
ONNX_OPSET = 17
"""An opset every onnxruntime of the last years runs, with every operator the policies use."""
CHECK_OBSERVATIONS = 1000
"""Random observations on which an ONNX export must act as torch does."""
CHECK_TOLERANCE = 1e-5


def deterministic_policy(agent: Any, latent_seed: int = 0) -> nn.Module:
    """The module that computes `agent`'s deterministic policy (eval mode, no gradients)."""
    module = agent.policy(latent_seed)
    module.eval()
    return freeze(module)


@dataclass(frozen=True)
class LoadedPolicy:
    """A run's deterministic policy, with its environment and the metadata an export carries."""

    module: nn.Module
    spec: EnvSpec
    algo: str
    metadata: dict[str, str]


def load_policy(source: str | Path, latent_seed: int = 0) -> LoadedPolicy:
    """The deterministic policy of a run directory (teacher, student, cohort member) or a policy.pt."""
    path = find_policy_file(source)
    try:
        saved, spec, run_config = load_saved_policy(path)
        agent = saved.agent
    except DcurError:
        raise
    except Exception as exc:  # a torch file of something else: one line, not the loader's traceback
        raise DcurError(f"{path} is not a dcur policy: {one_line(exc)}") from None
    module = deterministic_policy(agent, latent_seed)
    described = agent.describe_policy(latent_seed)
    metadata: dict[str, Any] = {
        "dcur.format_version": FORMAT_VERSION,
        **spec_provenance(spec),
        "dcur.algo": agent.algo,
        "dcur.computes": described["dcur.computes"],
        "dcur.input": f"{INPUT_NAME}: float32 [batch, {spec.observation_dim}]",
        "dcur.output": f"{OUTPUT_NAME}: float32 [batch, {spec.action_dim}], within the action bounds",
        "dcur.source": str(path.resolve()),
        "dcur.source_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        "dcur.hyperparameters": json.dumps(run_config, sort_keys=True),
        "dcur.version": __version__,
        "dcur.torch_version": torch.__version__,
    }
    seed = (run_config.get("train") or {}).get("seed") if isinstance(run_config, Mapping) else None
    if seed is not None:
        metadata["dcur.seed"] = seed
    config_file = path.parent / CONFIG_FILE
    if config_file.is_file():
        metadata["dcur.run"] = config_file.read_text().strip()
    metadata.update(described)
    return LoadedPolicy(module, spec, agent.algo, {key: _text(value) for key, value in metadata.items()})


def _text(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value)


@dataclass(frozen=True)
class ExportResult:
    path: Path
    format: str
    policy: LoadedPolicy
    check: ActionCheck | None
    """ONNX: onnxruntime against torch on the check's random observations (None: not checked)."""


def random_observations(obs_dim: int, count: int = CHECK_OBSERVATIONS, seed: int = 0) -> np.ndarray:
    """The check's observations: float32 N(0, 1) times 3, which covers most environments' ranges."""
    return (3.0 * np.random.default_rng(seed).standard_normal((count, obs_dim))).astype(np.float32)


def torch_actions(module: nn.Module, observations: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return module(torch.as_tensor(observations, dtype=torch.float32)).numpy()


def export_policy(source: str | Path, fmt: str, out: str | Path, latent_seed: int = 0,
                  check: bool = True) -> ExportResult:
    """Export the deterministic policy of `source` to `out`; an ONNX file is checked with onnxruntime."""
    if fmt not in FORMATS:
        raise DcurError(f"format is one of {', '.join(FORMATS)}, got {fmt!r}")
    out = Path(out)
    if out.is_dir():
        raise DcurError(f"--out {out} is a directory; give the file to write")
    if not out.parent.exists():
        raise DcurError(f"--out {out}: the directory {out.parent} does not exist")
    policy = load_policy(source, latent_seed)
    metadata = {**policy.metadata, "dcur.format": fmt}
    example = torch.zeros(2, policy.spec.observation_dim)
    if fmt == "torchscript":
        _write_torchscript(policy.module, example, metadata, out)
        return ExportResult(out, fmt, policy, None)
    _write_onnx(policy.module, example, metadata, out)
    result = check_onnx(out, policy.module, policy.spec.observation_dim) if check else None
    if result is not None and not result.ok:
        raise DcurError(f"{out}: onnxruntime's actions differ from torch's by more than {CHECK_TOLERANCE:g}: "
                        f"{result.describe()}")
    return ExportResult(out, fmt, policy, result)


def _write_torchscript(module: nn.Module, example: torch.Tensor, metadata: Mapping[str, str],
                       out: Path) -> None:
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        traced = torch.jit.trace(module, example, check_trace=False)
    torch.jit.save(traced, str(out), _extra_files={TORCHSCRIPT_METADATA: json.dumps(dict(metadata))})


def _write_onnx(module: nn.Module, example: torch.Tensor, metadata: Mapping[str, str], out: Path) -> None:
    try:
        import onnx
    except ModuleNotFoundError:
        raise DcurError("ONNX export needs onnx: pip install 'dcur-ros[deploy]'") from None
    with torch.no_grad(), warnings.catch_warnings():
        # The TorchScript-based exporter (dynamo=False) needs no onnxscript, and traces these small
        # feed-forward graphs exactly; its deprecation notice is not the user's concern.
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        torch.onnx.export(module, (example,), str(out), dynamo=False, opset_version=ONNX_OPSET,
                          input_names=[INPUT_NAME], output_names=[OUTPUT_NAME],
                          dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}})
    model = onnx.load(str(out))
    model.producer_name = "dcur-ros"
    model.producer_version = __version__
    model.doc_string = metadata["dcur.computes"]
    for key, value in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model)
    onnx.save(model, str(out))


@dataclass(frozen=True)
class ActionCheck:
    """How another runtime's actions compare with torch's on the same observations.

    A policy with a `candidates` method (BCQ's) takes an argmax over candidates. Where the best
    two candidates' Q1 are equal to
    within float32 rounding (a flat region of a ReLU critic gives exact ties), the last bits of
    another runtime's arithmetic may pick the other one: that observation is a `tie` when the
    other action is one of the tied best candidates, and is left out of `max_abs_difference`.
    Any other difference counts. A policy without candidates (TD3's, SAC's) has no ties.
    """

    observations: int
    max_abs_difference: float
    ties: int
    tolerance: float

    @property
    def ok(self) -> bool:
        return self.max_abs_difference <= self.tolerance

    def describe(self) -> str:
        text = f"max |difference| {self.max_abs_difference:.3g} on {self.observations} observations"
        return text + (f" ({self.ties} ties between equally valued candidates)" if self.ties else "")


def compare_actions(module: nn.Module, observations: np.ndarray, actions: np.ndarray,
                    tolerance: float = CHECK_TOLERANCE) -> ActionCheck:
    """Compare `actions` (from onnxruntime, say) with what `module` computes for `observations`."""
    observations = np.asarray(observations, dtype=np.float32)
    actions = np.asarray(actions, dtype=np.float64).reshape(len(observations), -1)
    expected = torch_actions(module, observations).astype(np.float64)
    if actions.shape != expected.shape:
        raise DcurError(f"actions of shape {actions.shape}; torch gives {expected.shape}")
    differences = np.abs(actions - expected).max(axis=1)
    ties = 0
    if callable(getattr(module, "candidates", None)) and np.any(differences > tolerance):
        with torch.no_grad():
            candidates, q1 = module.candidates(torch.as_tensor(observations))
        candidates, q1 = candidates.numpy().astype(np.float64), q1.numpy().astype(np.float64)
        for i in np.nonzero(differences > tolerance)[0]:
            best = q1[i].max()
            tied = q1[i] >= best - tolerance * max(1.0, abs(best))
            if tied.sum() > 1 and np.any(np.abs(candidates[i][tied] - actions[i]).max(axis=1) <= tolerance):
                ties += 1
                differences[i] = 0.0
    return ActionCheck(len(observations), float(differences.max(initial=0.0)), ties, tolerance)


def check_onnx(path: Path, module: nn.Module, obs_dim: int, count: int = CHECK_OBSERVATIONS) -> ActionCheck:
    """onnxruntime's actions against torch's on `count` random observations."""
    import onnxruntime as ort  # (not dcur_ros.deploy.runtime, which imports this module for policy.pt)

    observations = random_observations(obs_dim, count)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    actual = session.run([OUTPUT_NAME], {INPUT_NAME: observations})[0]
    return compare_actions(module, observations, actual)


__all__ = [
    "FORMATS",
    "ActionCheck",
    "ExportResult",
    "LoadedPolicy",
    "compare_actions",
    "deterministic_policy",
    "export_policy",
    "load_policy",
    "random_observations",
    "torch_actions",
]
