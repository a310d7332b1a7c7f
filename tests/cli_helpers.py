"""What the tests that run the installed CLIs share: where they are, a tiny policy, and one way to run them."""

import subprocess
import sys
from pathlib import Path

BIN = Path(sys.executable).parent
TINY = ["--policy.hidden_dim=24", "--policy.n_heads=2", "--policy.feedforward_dim=48", "--policy.n_encoder_layers=1",
        "--policy.n_decoder_layers=1", "--policy.context=16", "--policy.dmp_basis=20"]
COMMON = ["--policy.device=cpu", "--wandb.enable=false", "--num_workers=0", "--batch_size=4"]


def run(cmd, ok: bool = True, timeout: float = 900) -> subprocess.CompletedProcess:
    """Run a command; assert it succeeded (or, with ok=False, failed), showing its output's tail if not."""
    out = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout)
    assert (out.returncode == 0) == ok, (out.stdout[-2000:], out.stderr[-4000:])
    return out
