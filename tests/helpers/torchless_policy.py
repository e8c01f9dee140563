"""The policy node with torch made unimportable: `python -m tests.helpers.torchless_policy --ros-args ...`.

`sys.modules["torch"] = None` makes every `import torch` fail, so a node that runs here with the
ONNX backend provably runs without torch.
"""

from __future__ import annotations

import sys

if __name__ == "__main__":
    sys.modules["torch"] = None  # type: ignore[assignment]
    from dcur_nodes.policy import main

    code = main()
    # The node never got torch; say so for the test to check (it reads the node's log).
    print(f"torch imported: {sys.modules.get('torch') is not None}", flush=True)
    sys.exit(code)
