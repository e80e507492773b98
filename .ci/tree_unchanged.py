"""Run a command and fail if it changed the git tree (tracked or untracked, not ignored).

Usage: ``python .ci/tree_unchanged.py -- qpbench all --quick``. CI runs the README's
first command this way: a user's run must write only to ignored folders (``results/``).
"""

from __future__ import annotations

import hashlib
import subprocess
import sys


def tree_state() -> tuple[str, str]:
    """``git status`` (untracked files included) and a hash of the tracked diff."""
    status = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=all"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    diff = subprocess.run(["git", "diff", "HEAD"], capture_output=True, check=True).stdout
    return status, hashlib.sha256(diff).hexdigest()


def main(argv: list[str]) -> int:
    """Run ``argv`` (after ``--``); return its status, or 1 if the tree changed."""
    command = argv[argv.index("--") + 1 :] if "--" in argv else argv
    before = tree_state()
    code = subprocess.run(command).returncode
    after = tree_state()
    if code != 0:
        return code
    if after != before:
        new = sorted(set(after[0].splitlines()) ^ set(before[0].splitlines()))
        print(f"{' '.join(command)} changed the git tree:", *new, sep="\n  ", file=sys.stderr)
        return 1
    print(f"{' '.join(command)}: git tree unchanged")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
