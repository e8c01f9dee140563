"""`dcur export`: a run's deterministic policy as ONNX or TorchScript, checked against torch.

The runs are real and tiny (tests/helpers/policy_runs.py): a TD3 and a SAC teacher and a BCQ
cohort member. onnxruntime must act within 1e-5 of torch on 1,000 random observations, torch
being both the exported module and the agent's own `act` (TD3, SAC: deterministic; BCQ: its
select_action with the export's latents), so the export is checked against what the run
computes, not only against itself.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from dcur_ros.cli import main as dcur
from dcur_ros.deploy.policy import compare_actions, load_policy, torch_actions
from dcur_ros.results.policy_file import load_policy as load_saved_policy
from tests.helpers.policy_runs import ENV, tiny_runs
from tests.helpers.project import ROOT

TOLERANCE = 1e-5


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return tiny_runs(tmp_path_factory.getbasetemp() / "policy_runs")


def _observations(obs_dim: int, count: int = 1000) -> np.ndarray:
    # Wider than Pendulum's observations, so saturated and unsaturated actions are both covered.
    return np.random.default_rng(123).uniform(-4.0, 4.0, (count, obs_dim)).astype(np.float32)


def _agent_actions(run: Path, observations: np.ndarray, latent_seed: int) -> np.ndarray:
    """The agent's own act (deterministic) on each observation; BCQ's latents are the export's."""
    policy, _, _ = load_saved_policy(run)
    actions = []
    for obs in observations:
        if policy.algo == "bcq":
            # The export's latents are the first draw of this generator: same z, same selection.
            policy.agent.act_generators[0] = torch.Generator().manual_seed(latent_seed)
        actions.append(policy.act(obs, True, np.random.default_rng(0)))
    return np.asarray(actions)


@pytest.mark.parametrize("algo", ["td3", "sac", "bcq"])
def test_onnx_export_acts_as_torch_on_1000_random_observations(runs, tmp_path, capsys, algo):
    out = tmp_path / f"{algo}.onnx"
    argv = ["export", str(runs[algo]), "--format", "onnx", "--out", str(out), "--bcq-latent-seed", "7"]
    assert dcur(argv) == 0
    assert "onnxruntime matches torch" in capsys.readouterr().out
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    observations = _observations(3)
    exported = session.run(["action"], {"observation": observations})[0]
    assert exported.shape == (1000, 1)

    module = load_policy(runs[algo], latent_seed=7).module
    agent_actions = _agent_actions(runs[algo], observations, latent_seed=7)
    if algo == "bcq":
        # An argmax: where two candidates' Q1 are equal to float32 rounding either may win
        # (compare_actions counts those ties); every other action must agree within 1e-5.
        for other in (exported, agent_actions):
            check = compare_actions(module, observations, other, TOLERANCE)
            assert check.ok and check.ties <= 10, check.describe()
    else:
        assert np.abs(exported - torch_actions(module, observations)).max() <= TOLERANCE
        assert np.abs(exported - agent_actions).max() <= TOLERANCE
        # A policy that acts the same everywhere would pass the above trivially.
        assert np.ptp(exported) > 0.1


def test_exports_carry_dims_bounds_and_provenance(runs, tmp_path):
    run = runs["td3"]
    onnx_file, script_file = tmp_path / "p.onnx", tmp_path / "p.ts"
    assert dcur(["export", str(run), "--out", str(onnx_file)]) == 0
    assert dcur(["export", str(run), "--format", "torchscript", "--out", str(script_file)]) == 0

    onnx_meta = {p.key: p.value for p in onnx.load(str(onnx_file)).metadata_props}
    extra = {"dcur.json": ""}
    script = torch.jit.load(str(script_file), _extra_files=extra)
    script_meta = json.loads(extra["dcur.json"])
    digest = hashlib.sha256((run / "policy.pt").read_bytes()).hexdigest()
    for meta, fmt in ((onnx_meta, "onnx"), (script_meta, "torchscript")):
        assert meta["dcur.env_id"] == ENV and meta["dcur.algo"] == "td3" and meta["dcur.format"] == fmt
        assert (meta["dcur.observation_dim"], meta["dcur.action_dim"]) == ("3", "1")
        assert json.loads(meta["dcur.action_low"]) == [-2.0] and json.loads(meta["dcur.action_high"]) == [2.0]
        assert meta["dcur.source"] == str((run / "policy.pt").resolve())
        assert meta["dcur.source_sha256"] == digest
        assert json.loads(meta["dcur.run"])["command"] == "teach"
        assert json.loads(meta["dcur.hyperparameters"])["algo"]["hidden_sizes"] == [16, 16]
    # The TorchScript graph takes any batch and computes what torch does.
    observations = _observations(3)
    with torch.no_grad():
        scripted = script(torch.as_tensor(observations)).numpy()
    assert np.abs(scripted - torch_actions(load_policy(run).module, observations)).max() <= TOLERANCE


def test_bcq_export_says_what_it_computes(runs, tmp_path):
    out = tmp_path / "bcq.onnx"
    assert dcur(["export", str(runs["bcq"]), "--out", str(out), "--bcq-latent-seed", "3"]) == 0
    meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert meta["dcur.bcq_latents"] == "10" and meta["dcur.bcq_latent_seed"] == "3"
    assert "fixed latents" in meta["dcur.computes"] and "manual_seed(3)" in meta["dcur.computes"]
    # Another latent seed is another (deterministic) policy.
    other = tmp_path / "bcq_other.onnx"
    assert dcur(["export", str(runs["bcq"]), "--out", str(other), "--bcq-latent-seed", "4"]) == 0
    observations = _observations(3)
    a, b = (ort.InferenceSession(str(f)).run(["action"], {"observation": observations})[0]
            for f in (out, other))
    assert np.abs(a - b).max() > 1e-3


def test_a_bad_run_directory_is_a_one_line_error(runs, tmp_path, capsys):
    cases = {
        "missing": (tmp_path / "nowhere", "no such run directory"),
        "no policy": (runs["bcq_cohort"], "all_s1"),  # a cohort's directory: its members have policies
    }
    started = {name: subprocess.Popen([sys.executable, "-m", "dcur_ros.cli", "export", str(path), "--out",
                                       str(tmp_path / "x.onnx")], cwd=ROOT, text=True,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE)
               for name, (path, _) in cases.items()}
    for name, process in started.items():
        _, stderr = process.communicate(timeout=120)
        lines = [line for line in stderr.splitlines() if line.strip()]
        assert process.returncode == 2, (name, stderr)
        assert len(lines) == 1 and lines[0].startswith("dcur: error:"), (name, stderr)
        assert cases[name][1] in lines[0], (name, lines[0])
    # A file that is no policy gets past the path checks to the loader: the same one line (in this
    # process, where torch is loaded already; main's return value is the command's exit status).
    assert dcur(["export", str(runs["td3"] / "config.json"), "--out", str(tmp_path / "x.onnx")]) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("dcur: error:") and "policy" in lines[0], lines
    assert not (tmp_path / "x.onnx").exists()


def test_the_torch_free_runtime_names_the_policy_file_as_the_loader_does():
    from dcur_ros.deploy import metadata
    from dcur_ros.results import policy_file

    assert metadata.POLICY_FILE == policy_file.POLICY_FILE
