"""What every benchmark does with its result: stamp the commit, write the committed JSON, print it."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path


def save_result(path: Path, result: dict) -> None:
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()
    result = {**result, "commit": commit}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
