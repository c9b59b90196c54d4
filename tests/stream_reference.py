"""Reference fitted state of the motion and plan dictionaries, for the streaming-fit tests.

``tests/data/stream_reference.json`` holds, per dictionary, the sha256 of every
array of its ``state_dict`` (and of its config) fitted on a small seeded
dataset by the whole-table code of main before issue 12 (commit 22fef49). It
was written by running this file (``python tests/stream_reference.py``) with
that code installed, on one torch thread as the tests run; the streaming
tests regenerate the same dataset in several shard sizes and compare. Rerun
it only if a change of the fitted state is intended, and say so in the commit.
Floating arrays hash as float32: the last float64 bit of a covariance (a
vectorised reduction) differs between CPUs, its float32 rounding almost never
(a chance of about 1e-9 per element). The file was made again that way, on
code whose float64 digests equalled the recorded ones on the recording CPU.
"""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

REFERENCE = Path(__file__).resolve().parent / "data" / "stream_reference.json"
DATASET = {"missions": 30, "regions": 10, "jammers": 3, "seed": 20_260}


def make_dataset(root: Path, shard_size: int):
    """Generate the reference dataset into ``root`` with this shard size and open it."""
    from gdbn.datasets.generate import generate_dataset
    from gdbn.datasets.storage import load_dataset

    return load_dataset(generate_dataset(root, shard_size=shard_size, workers=1, **DATASET))


def state_digest(dictionary) -> dict[str, str]:
    """Return the sha256 of every state_dict array (dtype, shape and bytes) and of the config."""
    arrays, config = dictionary.state_dict()
    out = {}
    for key in sorted(arrays):
        a = torch.as_tensor(arrays[key])
        if a.is_floating_point():
            a = a.to(torch.float32)
        a = a.contiguous()
        h = hashlib.sha256(f"{a.dtype}{tuple(a.shape)}".encode())
        h.update(a.numpy().tobytes())
        out[key] = h.hexdigest()
    text = json.dumps(config, sort_keys=True, default=str)
    out["__config__"] = hashlib.sha256(text.encode()).hexdigest()
    return out


def main() -> None:
    from gdbn.models.motion import MotionDictionary
    from gdbn.models.plan import PlanDictionary

    # As the tests run (tests/conftest.py): torch's reductions, hence the last
    # bits of the letters' covariances, depend on the number of threads.
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        ds = make_dataset(Path(tmp) / "d", shard_size=DATASET["missions"])
        ref = {
            "dataset": DATASET,
            "motion": state_digest(MotionDictionary(random_state=0).fit_dataset(ds)),
            "plan": state_digest(PlanDictionary(random_state=0).fit_dataset(ds)),
            "numpy": np.__version__,
            "torch": torch.__version__,
        }
    REFERENCE.write_text(json.dumps(ref, indent=1, sort_keys=True) + "\n")
    print(f"wrote {REFERENCE}", file=sys.stderr)


if __name__ == "__main__":
    main()
