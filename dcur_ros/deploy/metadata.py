"""The metadata an exported policy carries, and what a runner reads from it (no torch here).

An ONNX export holds it as the model's `metadata_props`, a TorchScript export as the extra file
`extra/dcur.json` (one JSON object): the same string keys and values in both.

| key | value |
|---|---|
| `dcur.format_version` | this layout's version (`1`) |
| `dcur.env_id`, `dcur.observation_dim`, `dcur.action_dim`, `dcur.max_episode_steps` | the environment |
| `dcur.action_low`, `dcur.action_high` | the action bounds, JSON lists |
| `dcur.algo` | td3, sac or bcq |
| `dcur.computes` | in words, what the graph computes (for BCQ: its latents) |
| `dcur.input`, `dcur.output` | the graph's tensors: names, dtype, shapes |
| `dcur.source`, `dcur.source_sha256` | the policy.pt it was exported from and its hash |
| `dcur.seed`, `dcur.hyperparameters` | the run's seed and its RunConfig (JSON) |
| `dcur.run` | the run directory's config.json (JSON), when there is one |
| `dcur.version`, `dcur.torch_version`, `dcur.format` | who exported it, and as what |
| `dcur.bcq_latents`, `dcur.bcq_latent_seed` | BCQ only: how many fixed latents, drawn from which seed |
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from dcur_ros.errors import DcurError, one_line

FORMAT_VERSION = "1"
"""The version of the metadata layout below; a reader refuses files with another."""
TORCHSCRIPT_METADATA = "dcur.json"
"""The TorchScript archive's extra file holding the metadata (a JSON object of strings)."""
INPUT_NAME, OUTPUT_NAME = "observation", "action"
"""The exported graph's input (float32 [batch, obs_dim]) and output (float32 [batch, act_dim])."""
POLICY_FILE = "policy.pt"
"""A run's saved policy (`dcur_ros.results.policy_file.POLICY_FILE`; that module imports torch)."""


@dataclass(frozen=True)
class PolicyInfo:
    """What a deployed policy needs to be run: dimensions, bounds, and where it came from."""

    env_id: str
    algo: str
    observation_dim: int
    action_dim: int
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    metadata: Mapping[str, str]
    """Everything the file carries (provenance included), as strings."""


def info_from_metadata(metadata: Mapping[str, str], source: str) -> PolicyInfo:
    """The `PolicyInfo` of an exported file's metadata; a DcurError if it is not a dcur export."""
    version = metadata.get("dcur.format_version")
    if version is None:
        raise DcurError(f"{source} has no dcur metadata: export policies with `dcur export`")
    if version != FORMAT_VERSION:
        raise DcurError(f"{source} has dcur metadata version {version}; this dcur reads {FORMAT_VERSION}")
    try:
        return PolicyInfo(
            env_id=metadata["dcur.env_id"], algo=metadata["dcur.algo"],
            observation_dim=int(metadata["dcur.observation_dim"]),
            action_dim=int(metadata["dcur.action_dim"]),
            action_low=tuple(float(x) for x in json.loads(metadata["dcur.action_low"])),
            action_high=tuple(float(x) for x in json.loads(metadata["dcur.action_high"])),
            metadata=dict(metadata))
    except (KeyError, ValueError, TypeError) as exc:
        raise DcurError(f"{source}: incomplete dcur metadata ({one_line(exc)})") from None


def find_policy_file(source: str | Path) -> Path:
    """The policy.pt of a run directory, or `source` itself if it is a file; a one-line DcurError else.

    Torch-free, so a wrong path fails before torch is imported.
    """
    source = Path(source)
    if not source.exists():
        raise DcurError(f"{source}: no such run directory or policy file")
    if source.is_file():
        return source
    path = source / POLICY_FILE
    if not path.is_file():
        members = sorted(p.parent.name for p in source.glob(f"*/{POLICY_FILE}"))
        hint = (f"; these directories in it have one (cohort members?): {', '.join(members)}" if members
                else " (is the run finished?)")
        raise DcurError(f"{source} holds no policy ({POLICY_FILE}){hint}")
    return path
