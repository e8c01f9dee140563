"""Benchmark: rosbags' typestore against hand-written CDR, for each message with both codecs.

In one run, on the same data, side by side (best of `--repeats` timings each):

* TransitionBatch of 20k Hopper-sized rows (observation_dim 11, action_dim 3), the
  player's message: encode and decode, `dcur_ros.messages` (typestore) against the
  hand-written numpy codec (`dcur_ros.messages.reference`);
* bulk Transition decode of `--n` messages into TransitionArrays (the bag loader's path):
  the hand-written numpy view (`dcur_ros.messages.decode_transitions`) against the
  typestore, one `deserialize_cdr` per message then stacked;
* one Transition encode (what `BagWriter.write_transition` does per step).

The ratio column is typestore time / hand-written time (> 1: the typestore is slower).
Both implementations must produce the same bytes and arrays; the script checks that
before timing.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_codecs.py [--rows 20000] [--n 20000] [--repeats 7]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchkit import print_table_row  # noqa: E402
from dcur_ros import messages  # noqa: E402
from dcur_ros.messages import reference as cdr_reference  # noqa: E402
from dcur_ros.transitions import Transition, TransitionArrays, random_arrays  # noqa: E402

OBS, ACT = 11, 3
MEASURES = "rosbags' typestore against hand-written CDR (typestore time / hand-written time)"


def hopper_arrays(n: int) -> TransitionArrays:
    return random_arrays(n, OBS, ACT, episode_length=1000, terminal_fraction=0.01)


def best_ms(fn: Callable[[], object], repeats: int, number: int = 1) -> float:
    """Best of `repeats` timings of `number` calls, in ms per call."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - start) / number)
    return best * 1e3


def typestore_bulk_decode(data: list[bytes]) -> TransitionArrays:
    """The typestore way: one message object per Transition, then stacked."""
    store = messages.get_typestore()
    msgs = [store.deserialize_cdr(d, messages.TRANSITION_TYPE) for d in data]
    return TransitionArrays(
        first_index=int(msgs[0].index),
        episode=np.array([m.episode for m in msgs], dtype=np.uint32),
        step=np.array([m.step for m in msgs], dtype=np.uint32),
        observations=np.stack([m.observation for m in msgs]),
        actions=np.stack([m.action for m in msgs]),
        rewards=np.array([m.reward for m in msgs], dtype=np.float64),
        next_observations=np.stack([m.next_observation for m in msgs]),
        terminated=np.array([m.terminated for m in msgs], dtype=bool),
        truncated=np.array([m.truncated for m in msgs], dtype=bool),
    )


def same_arrays(a: TransitionArrays, b: TransitionArrays) -> bool:
    names = ("episode", "step", "observations", "actions", "rewards", "next_observations",
             "terminated", "truncated")
    return a.first_index == b.first_index and all(
        np.array_equal(getattr(a, n), getattr(b, n)) for n in names
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=20_000, help="rows of the TransitionBatch")
    parser.add_argument("--n", type=int, default=20_000, help="Transition messages to bulk-decode")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()

    arrays = hopper_arrays(max(args.rows, args.n))
    rows = args.rows
    batch = messages.encode_batch(arrays, 0, rows)
    assert batch == cdr_reference.encode_batch(arrays, 0, rows), "batch encoders disagree"
    assert same_arrays(messages.decode_batch(batch), cdr_reference.decode_batch(batch)), "decoders disagree"

    transitions = [
        Transition(int(i), int(arrays.episode[i]), int(arrays.step[i]), arrays.observations[i],
                   arrays.actions[i], float(arrays.rewards[i]), arrays.next_observations[i],
                   bool(arrays.terminated[i]), bool(arrays.truncated[i]))
        for i in range(args.n)
    ]
    data = [cdr_reference.encode_transition(t) for t in transitions]
    assert all(messages.encode_transition(t) == d for t, d in zip(transitions[:100], data, strict=False))
    bulk = messages.decode_transitions(data)
    assert same_arrays(bulk, typestore_bulk_decode(data)), "bulk decoders disagree"

    r = args.repeats
    bulk_repeats = max(1, r // 3)
    t0 = transitions[0]
    results = [
        (f"TransitionBatch encode ({rows} rows, {len(batch) / 1e6:.1f} MB)",
         best_ms(lambda: messages.encode_batch(arrays, 0, rows), r, 5),
         best_ms(lambda: cdr_reference.encode_batch(arrays, 0, rows), r, 5)),
        (f"TransitionBatch decode ({rows} rows)",
         best_ms(lambda: messages.decode_batch(batch), r, 20),
         best_ms(lambda: cdr_reference.decode_batch(batch), r, 20)),
        (f"Transition bulk decode ({args.n} messages)",
         best_ms(lambda: typestore_bulk_decode(data), bulk_repeats),
         best_ms(lambda: messages.decode_transitions(data), bulk_repeats)),
        ("Transition encode (one message)",
         best_ms(lambda: messages.encode_transition(t0), r, 2000),
         best_ms(lambda: cdr_reference.encode_transition(t0), r, 2000)),
    ]
    print(f"{'codec':<44} {'typestore ms':>13} {'hand-written ms':>16} {'ratio ts/hw':>12}")
    for name, ts_ms, hw_ms in results:
        print(f"{name:<44} {ts_ms:>13.4f} {hw_ms:>16.4f} {ts_ms / hw_ms:>12.2f}")
    print("(library: typestore for TransitionBatch and single messages, hand-written for the bulk decode)")
    encode, decode, bulk, single = (ts_ms / hw_ms for _, ts_ms, hw_ms in results)
    print_table_row("bench_codecs", MEASURES,
                    f"TransitionBatch encode {encode:.2f}, decode {decode:.2f}; bulk Transition decode: "
                    f"hand-written {bulk:.0f}x faster; one Transition encode {single:.2f}")


if __name__ == "__main__":
    main()
