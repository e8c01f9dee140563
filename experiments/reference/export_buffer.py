#!/usr/bin/env python3
"""Export a dcur teacher bag to the reference code's buffer file, read with rosbags (not dcur's reader)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
import yaml
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

TRANSITIONS_TOPIC = "/dcur/transitions"
MSGTYPE = "dcur_interfaces/msg/Transition"
MSG_FILE = Path(__file__).resolve().parents[2] / "msg_defs/dcur_interfaces/msg/Transition.msg"
REFERENCE_SIZE = 1_000_000
"""td3Student's replay_size and buffer_size: it loads exactly this many rows."""


def buffer_name(steps: int) -> str:
    """The file name td3Student parses: dtype, then key-value pairs (`sanity_check_args`)."""
    return f"final_buffer-maxsize-{REFERENCE_SIZE}-steps-{steps}-noise-0.1.p"


def read_bag(bag: Path) -> tuple[dict[str, np.ndarray], dict[str, object]]:
    """Every transition of `bag` in index order, checked for gaps, and the bag's dcur provenance."""
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(MSG_FILE.read_text(), MSGTYPE))
    columns: dict[str, list] = {name: [] for name in ("index", "episode", "step", "obs", "act", "rew",
                                                      "obs2", "terminated", "truncated")}
    with Reader(bag) as reader:
        connections = [c for c in reader.connections if c.topic == TRANSITIONS_TOPIC]
        if not connections:
            raise SystemExit(f"error: {bag} has no {TRANSITIONS_TOPIC} topic")
        for connection, _, raw in reader.messages(connections=connections):
            msg = store.deserialize_cdr(raw, connection.msgtype)
            for name, value in (("index", msg.index), ("episode", msg.episode), ("step", msg.step),
                                ("obs", msg.observation), ("act", msg.action), ("rew", msg.reward),
                                ("obs2", msg.next_observation), ("terminated", msg.terminated),
                                ("truncated", msg.truncated)):
                columns[name].append(value)
    arrays = {name: np.asarray(values) for name, values in columns.items()}
    order = np.argsort(arrays["index"], kind="stable")
    arrays = {name: values[order] for name, values in arrays.items()}
    if not np.array_equal(arrays["index"], np.arange(len(order))):
        raise SystemExit(f"error: {bag}: transition indices are not 0..{len(order) - 1} without gaps")
    metadata = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    custom = metadata.get("custom_data") or {}
    return arrays, {key: _json_or_text(value) for key, value in custom.items() if key.startswith("dcur.")}


def _json_or_text(value: str) -> object:
    try:
        return json.loads(value)
    except json.JSONDecodeError:
        return value


def spinup_done(arrays: dict[str, np.ndarray], max_ep_len: int) -> np.ndarray:
    """SpinningUp's teacher stored `d = False if ep_len == max_ep_len else d`: no done at the time limit."""
    at_limit = arrays["step"] == max_ep_len - 1
    return (arrays["terminated"].astype(bool) & ~at_limit).astype(np.float32)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("bag", type=Path, help="the teacher's bag directory (TEACHER_RUN/bag)")
    parser.add_argument("--out", type=Path, required=True,
                        help="directory for T_SOURCE/buffer/final_buffer-...p")
    parser.add_argument("--pad-to", type=int, default=None,
                        help="probes only: pad a shorter bag with zero rows to 1M (the runner refuses "
                             "a padded buffer unless --probe, and any window that reaches the padding)")
    args = parser.parse_args(argv)
    if not (args.bag / "metadata.yaml").is_file():
        print(f"error: {args.bag} is not a rosbag2 directory (no metadata.yaml)", file=sys.stderr)
        return 2
    arrays, provenance = read_bag(args.bag)
    n = len(arrays["index"])
    if args.pad_to is None and n < REFERENCE_SIZE:
        print(f"error: the bag holds {n} transitions; td3Student loads {REFERENCE_SIZE} "
              f"(use --pad-to {REFERENCE_SIZE} for a cost probe only)", file=sys.stderr)
        return 2
    rows = max(n, REFERENCE_SIZE)
    max_ep_len = int(provenance.get("dcur.max_episode_steps", 1000))
    done = spinup_done(arrays, max_ep_len)
    changed = int(arrays["terminated"].sum() - done.sum())
    env_id = str(provenance["dcur.env_id"])
    algo, seed = provenance.get("dcur.algo", "td3"), provenance.get("dcur.seed", 0)
    t_source = f"{env_id.split('-')[0].lower()}_{algo}_s{seed}"

    def column(values: np.ndarray, width: int | None) -> np.ndarray:
        shape = (rows,) if width is None else (rows, width)
        out = np.zeros(shape, dtype=np.float32)
        out[:n] = values
        return out

    obs_dim, act_dim = arrays["obs"].shape[1], arrays["act"].shape[1]
    target = args.out / t_source / "buffer" / buffer_name(rows if args.pad_to else n)
    target.parent.mkdir(parents=True, exist_ok=True)
    torch.save({
        "obs": column(arrays["obs"], obs_dim), "obs2": column(arrays["obs2"], obs_dim),
        "act": column(arrays["act"], act_dim), "rew": column(arrays["rew"], None), "done": column(done, None),
        "params": {"logger": {"output_dir": f"{env_id.lower()}/{t_source}"}},
    }, target)
    sidecar = {"bag": str(args.bag), "transitions": n, "padded_to": rows if n < rows else None,
               "t_source": t_source, "env_id": env_id, "terminated_at_time_limit_cleared": changed,
               "provenance": provenance}
    (target.parent / "export.json").write_text(json.dumps(sidecar, indent=2) + "\n")
    print(f"{target}: {n} transitions" + (f", padded with zeros to {rows}" if n < rows else "")
          + f"; {changed} terminations at the time limit stored as not done (SpinningUp's rule)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
