"""Import every module of the runtime packages, as the bare install (no extras) has them.

The main job does not reach every module (DEM import, reports, campaigns), so a
module-level import of an undeclared package could hide there. A module may need an
optional extra only lazily, behind an ImportError that names its install command.
"""

import importlib
import pkgutil
import sys

PACKAGES = ("sim", "hda", "guidance")


def main() -> int:
    failures = []
    n = 0
    for name in PACKAGES:
        pkg = importlib.import_module(name)
        for mod in pkgutil.walk_packages(pkg.__path__, prefix=f"{name}."):
            n += 1
            try:
                importlib.import_module(mod.name)
            except ImportError as e:
                if "pip install" not in str(e):  # not a named optional extra
                    failures.append(f"{mod.name}: {type(e).__name__}: {e}")
    for f in failures:
        print(f"import check: {f}", file=sys.stderr)
    print(f"import check: {n} modules, {len(failures)} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
