"""Print one of the README's set-up commands, exactly as written, for `.ci/run` to run.

``python .ci/readme_command.py main`` prints the first command block under "Set up a
fresh machine" (install and fly the main job), ``... test`` the second (install and pass
the tests). CI runs what the README says, so the two cannot drift apart.
"""

import re
import sys
from pathlib import Path

SECTION = "## Set up a fresh machine"


def commands(readme: str) -> list[str]:
    """The ```bash blocks of the set-up section, in order."""
    start = readme.index(SECTION)
    end = readme.find("\n## ", start + len(SECTION))
    section = readme[start : end if end > 0 else None]
    return [b.strip() for b in re.findall(r"```bash\n(.*?)```", section, flags=re.S)]


if __name__ == "__main__":
    which = {"main": 0, "test": 1}[sys.argv[1]]
    blocks = commands((Path(__file__).parent.parent / "README.md").read_text())
    if len(blocks) < 2:
        sys.exit("README.md: the set-up section must hold two ```bash blocks (main job, tests)")
    print(blocks[which])
