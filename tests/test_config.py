"""The hyperparameter API (config_fields / config_from_values / config_values) and `dcur config show`."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import typing
from pathlib import Path

import numpy as np
import pytest

from dcur_ros.config import (
    ALGORITHMS,
    ConfigField,
    RunConfig,
    TrainConfig,
    apply_overrides,
    config_fields,
    config_from_values,
    config_values,
    default_algo_config,
    to_dict,
)
from dcur_ros.errors import DcurError

ALGOS = sorted(ALGORITHMS)
REPO = Path(__file__).resolve().parents[1]


def default_run(algo: str) -> RunConfig:
    return RunConfig(algo, TrainConfig(), default_algo_config(algo))


@pytest.mark.parametrize("algo", ALGOS)
def test_config_fields_cover_every_field_with_a_doc(algo: str) -> None:
    fields = config_fields(algo)
    assert all(isinstance(f, ConfigField) for f in fields)
    expected = [("train", f) for f in dataclasses.fields(TrainConfig)]
    expected += [("algo", f) for f in dataclasses.fields(ALGORITHMS[algo].config)]
    assert [f.key for f in fields] == [f"{section}.{f.name}" for section, f in expected]
    defaults = to_dict(default_run(algo))
    for field, (section, dc_field) in zip(fields, expected, strict=True):
        assert field.name == dc_field.name
        owner = TrainConfig if section == "train" else ALGORITHMS[algo].config
        assert field.hint == typing.get_type_hints(owner)[field.name]
        assert field.default == getattr(owner(), field.name)
        default = list(field.default) if isinstance(field.default, tuple) else field.default
        assert default == defaults[section][field.name]
    # Every hyperparameter must say what it is: add an attribute docstring under a new field.
    undocumented = [f.key for f in fields if not f.doc.strip()]
    assert not undocumented, f"fields without an attribute docstring: {undocumented}"
    for f in fields:
        assert "\n" not in f.doc and "  " not in f.doc and f.doc == f.doc.strip(), f.key


def test_config_fields_details() -> None:
    by_key = {f.key: f for f in config_fields("sac")}
    assert by_key["algo.target_entropy"].hint == float | None
    assert by_key["algo.target_entropy"].default is None
    assert by_key["algo.hidden_sizes"].hint == tuple[int, ...]
    assert by_key["algo.hidden_sizes"].default == (256, 256)
    assert by_key["train.overlap_standardize"].hint is bool
    epochs = by_key["train.epochs"]
    assert (epochs.name, epochs.hint, epochs.default) == ("epochs", int, 250)
    assert epochs.doc.startswith("Training epochs; DCUR uses 250 x 4000")
    # Multi-line docstrings become one paragraph.
    assert "window is refreshed every `update_every` gradient steps" in by_key["train.update_every"].doc
    # A returned list is the caller's to change.
    config_fields("sac").clear()
    assert len(config_fields("sac")) == len(by_key)
    with pytest.raises(DcurError, match="unknown algorithm"):
        config_fields("ppo")


NON_DEFAULT = {
    "td3": {"train.epochs": 3, "train.overlap_hidden_sizes": [16], "train.time_predictor_lr": 3e-4,
            "train.overlap_standardize": False, "algo.hidden_sizes": [64, 32], "algo.policy_delay": 3},
    "sac": {"algo.target_entropy": -2.5, "algo.learn_alpha": True, "train.seed": 7},
    "bcq": {"algo.latent_dim": 4, "algo.vae_hidden_sizes": [8, 8, 8], "train.overlap_patience": 2},
}


@pytest.mark.parametrize("algo", ALGOS)
def test_round_trip(algo: str) -> None:
    cfg = default_run(algo)
    values = config_values(cfg)
    assert list(values) == [f.key for f in config_fields(algo)]
    assert all(not isinstance(v, tuple) for v in values.values()), "tuples come out as lists"
    assert config_from_values(algo, values) == cfg
    assert config_from_values(algo, {}) == cfg  # missing keys keep their defaults

    changed = config_from_values(algo, NON_DEFAULT[algo])
    assert changed != cfg
    back = config_values(changed)
    for key, value in NON_DEFAULT[algo].items():
        assert back[key] == value
    assert config_from_values(algo, back) == changed
    # Through JSON (as a ROS parameter file or config.json would carry them).
    assert config_from_values(algo, json.loads(json.dumps(back))) == changed
    # Optionals: None and a value both survive.
    optional = {"sac": "algo.target_entropy", "bcq": "algo.latent_dim"}.get(algo)
    if optional is not None:
        assert back[optional] is not None
        unset = config_from_values(algo, {**back, optional: None})
        assert config_values(unset)[optional] is None
        assert config_from_values(algo, config_values(unset)) == unset


def test_values_are_coerced_to_the_field_types() -> None:
    cfg = config_from_values("td3", {"train.overlap_lr": 1, "train.epochs": 12.0,
                                     "algo.hidden_sizes": (32, 32)})
    assert cfg.train.overlap_lr == 1.0 and isinstance(cfg.train.overlap_lr, float)
    assert cfg.train.epochs == 12 and isinstance(cfg.train.epochs, int)
    assert cfg.algo.hidden_sizes == (32, 32)
    assert cfg == apply_overrides(default_run("td3"), ["overlap_lr=1", "epochs=12", "hidden_sizes=32,32"])


@pytest.mark.parametrize("values", [
    {"train.nope": 1},
    {"epochs": 10},  # keys are dotted, as in config_fields
    {"algo.learn_alpha": True},  # a SAC key, not TD3's
    {"algo_name": "sac"},
])
def test_unknown_keys_raise(values: dict) -> None:
    with pytest.raises(DcurError, match="unknown config key"):
        config_from_values("td3", values)


@pytest.mark.parametrize(("key", "value"), [
    ("train.epochs", "10"),
    ("train.epochs", 1.5),
    ("train.epochs", True),
    ("train.epochs", None),
    ("train.overlap_lr", "1e-3"),
    ("train.overlap_lr", False),
    ("train.overlap_lr", math.nan),
    ("train.overlap_standardize", 1),
    ("train.overlap_standardize", "true"),
    ("train.overlap_hidden_sizes", 256),
    ("train.overlap_hidden_sizes", [256, "x"]),
    ("algo.hidden_sizes", [1.5]),
])
def test_bad_types_raise(key: str, value: object) -> None:
    with pytest.raises(DcurError, match=f"bad value .* for {key}"):
        config_from_values("td3", {key: value})


@pytest.mark.parametrize(("key", "value", "match"), [
    ("train.overlap_val_fraction", 1.0, "overlap_val_fraction"),
    ("train.overlap_val_fraction", 0.0, "overlap_val_fraction"),
    ("train.overlap_epochs", 0, "overlap_epochs"),
    ("train.overlap_patience", -1, "overlap_patience"),
    ("train.overlap_lr", -1.0, "overlap_lr"),
    ("train.overlap_batch_size", 0, "overlap_batch_size"),
    ("train.overlap_hidden_sizes", [], "overlap_hidden_sizes"),
    ("train.overlap_hidden_sizes", [0], "overlap_hidden_sizes"),
    ("train.overlap_states", -1, "overlap_states"),
    ("train.time_predictor_hidden_sizes", [4, -1], "time_predictor_hidden_sizes"),
    ("train.time_predictor_lr", 0.0, "time_predictor_lr"),
    ("train.time_predictor_batch_size", 0, "time_predictor_batch_size"),
    ("train.time_predictor_val_fraction", 1.0, "time_predictor_val_fraction"),
    ("algo.gamma", 1.5, "gamma"),
])
def test_invalid_values_raise(key: str, value: object, match: str) -> None:
    with pytest.raises(DcurError, match=match):
        config_from_values("td3", {key: value})
    raw = ",".join(map(str, value)) if isinstance(value, list) else str(value)
    if raw:
        with pytest.raises(DcurError, match=match):
            apply_overrides(default_run("td3"), [f"{key}={raw}"])


def test_overlap_and_time_predictor_settings_are_recorded() -> None:
    cfg = apply_overrides(default_run("td3"), [
        "overlap_lr=3e-4", "overlap_epochs=20", "overlap_batch_size=100", "overlap_patience=100",
        "overlap_val_fraction=0.25", "overlap_standardize=false", "overlap_hidden_sizes=64,64",
        "time_predictor_lr=1e-4", "time_predictor_batch_size=64", "time_predictor_val_fraction=0.2",
        "time_predictor_hidden_sizes=128", "time_predictor_epochs=80",
    ])
    train = to_dict(cfg)["train"]  # what config.json records
    assert train["overlap_lr"] == 3e-4 and train["overlap_epochs"] == 20
    assert train["overlap_batch_size"] == 100 and train["overlap_patience"] == 100
    assert train["overlap_val_fraction"] == 0.25 and train["overlap_standardize"] is False
    assert train["overlap_hidden_sizes"] == [64, 64]
    assert train["time_predictor_lr"] == 1e-4 and train["time_predictor_batch_size"] == 64
    assert train["time_predictor_val_fraction"] == 0.2 and train["time_predictor_hidden_sizes"] == [128]
    assert train["time_predictor_epochs"] == 80


def test_overlap_setting_from_set_reaches_the_classifier(monkeypatch: pytest.MonkeyPatch) -> None:
    import torch

    import dcur_ros.appendix.overlap as overlap_module
    import dcur_ros.learn as learn
    from dcur_ros.buffers import TeacherData
    from dcur_ros.transitions import TransitionArrays

    cfg = apply_overrides(default_run("td3"), [
        "overlap_states=120", "overlap_epochs=3", "overlap_patience=50", "overlap_hidden_sizes=8,4",
        "overlap_lr=0.02", "overlap_batch_size=16", "overlap_val_fraction=0.25",
    ])
    rng = np.random.default_rng(0)
    n = 200
    obs = rng.normal(size=(n, 3))
    teacher = TeacherData(n, 3, 1)
    teacher.append(TransitionArrays(
        first_index=0, episode=np.zeros(n, dtype=np.uint32), step=np.arange(n, dtype=np.uint32),
        observations=obs, actions=rng.uniform(-1, 1, (n, 1)), rewards=rng.normal(size=n),
        next_observations=obs, terminated=np.zeros(n, dtype=bool), truncated=np.zeros(n, dtype=bool),
    ))
    student_states = rng.normal(3.0, 1.0, size=(cfg.train.overlap_states, 3)).astype(np.float32)

    def fake_collect(agent, env, count, max_ep_len, member):
        assert count == cfg.train.overlap_states and member == 0
        return student_states

    seen: dict[str, object] = {}
    real_classifier, real_adam, real_overlap = (overlap_module._classifier, torch.optim.Adam,
                                                overlap_module.overlap)

    def spy_classifier(obs_dim, hidden):
        seen["hidden"] = hidden
        return real_classifier(obs_dim, hidden)

    def spy_adam(params, lr, **kwargs):
        seen["lr"] = lr
        return real_adam(params, lr=lr, **kwargs)

    def spy_overlap(*args, **kwargs):
        seen["result"] = result = real_overlap(*args, **kwargs)
        return result

    monkeypatch.setattr(learn, "collect_states", fake_collect)
    monkeypatch.setattr(overlap_module, "_classifier", spy_classifier)
    monkeypatch.setattr(overlap_module.torch.optim, "Adam", spy_adam)
    monkeypatch.setattr(overlap_module, "overlap", spy_overlap)
    value = learn.measure_overlap(None, None, teacher, (0, n), cfg.train, seed=1)

    result = seen["result"]
    assert value == result.overlap and 0.0 <= value <= 1.0
    assert seen["hidden"] == (8, 4) and seen["lr"] == 0.02
    assert result.epochs_run == 3  # overlap_epochs, not the default 100 (patience 50 never stops it)
    assert result.samples_per_class == 120

    # With the defaults the same call trains the default classifier.
    seen.clear()
    default_train = dataclasses.replace(cfg.train, overlap_epochs=TrainConfig.overlap_epochs,
                                        overlap_hidden_sizes=TrainConfig.overlap_hidden_sizes)
    learn.measure_overlap(None, None, teacher, (0, n), default_train, seed=1)
    assert seen["hidden"] == (256, 256) and seen["result"].epochs_run > 3


def test_config_show_cli() -> None:
    proc = subprocess.run([sys.executable, "-m", "dcur_ros.cli", "config", "show", "--algo", "sac"],
                          cwd=REPO, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "COLUMNS": "120"})
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    for key in ("train.epochs", "algo.learn_alpha", "train.overlap_lr", "train.time_predictor_lr"):
        assert key in out, key
    assert "algo.policy_delay" not in out  # TD3's, not SAC's
    assert "--set key=value" in out
    row = next(line for line in out.splitlines() if line.startswith("train.overlap_hidden_sizes"))
    assert row.split()[1] == "256,256"
    row = next(line for line in out.splitlines() if line.startswith("algo.target_entropy"))
    assert row.split()[1] == "none"
    assert max(len(line) for line in out.splitlines()) <= 120


def test_config_show_markdown_and_help(capsys: pytest.CaptureFixture[str]) -> None:
    from dcur_ros.cli import main

    assert main(["config", "show", "--algo", "bcq", "--format", "markdown"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "| key | default | description |"
    assert len(lines) == 2 + len(config_fields("bcq"))
    assert any(line.startswith("| `algo.vae_hidden_sizes` | `750,750` |") for line in lines)
    with pytest.raises(SystemExit) as exit_info:
        main(["config", "show", "--help"])
    assert exit_info.value.code == 0
    assert "--set" in capsys.readouterr().out
