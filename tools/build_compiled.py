"""Opt-in: a copy of canest whose estimator core is compiled to C with mypyc.

The installed package stays pure Python; nothing here runs on ``pip install``.
This builds a *separate* copy of the package, out of the source tree, in which
the tick path's modules (``COMPILED_MODULES``) are C extensions and everything
else is the same Python source::

    python tools/build_compiled.py                    # -> build/compiled/ (~20-40 s)
    PYTHONPATH=build/compiled canest demo             # runs the compiled copy
    PYTHONPATH=build/compiled python3 benchmarks/bench_estimators.py
    python tools/build_compiled.py --check            # exit 1 if the copy is stale

Needs mypyc (it ships with ``mypy``, in the ``test`` extra) and a C compiler
with the Python headers (Debian: ``build-essential python3-dev``); without
them it stops with a one-line error and the pure package works as before.

Python imports an extension module before a ``.py`` of the same name, so
with ``PYTHONPATH=build/compiled`` every ``import canest...`` resolves to the
copy (its log child process too: it inherits the package root). The copy is
a snapshot: edit the source and it is stale until rebuilt -- ``--check``
compares the SHA-256 of every file against the source tree's, recorded in
``COMPILED.json`` at build time.

``base.py`` stays interpreted: mypyc 2.x emits C that does not compile for its
``IntFlag`` members (they are read as tagged ints), and it only holds types.
The ``NamedTuple`` states, ``tuple.__new__``, modules passed as ``ModuleType``
and ``getattr`` on them all compile unchanged; module-level constants that are
not ``Final`` stay patchable (mypyc looks them up in the module's dict), and
methods of the compiled ``ObserverRunner`` can be replaced for interpreted
callers. ``benchmarks/bench_compiled.py`` times both and checks that they
give the same estimates bit for bit.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_OUT = REPO / "build" / "compiled"

#: the tick path: the observers' functional cores, the tire law, pre-processing, the
#: stateful wrapper. One mypyc group, so that calls between them are native C calls.
#: Not ekf_dugoff.py: its numpy matrix algebra is untyped (Any) to mypyc, and compiled it
#: ran 0.9x the speed of the interpreted one (benchmarks/bench_compiled.py).
COMPILED_MODULES = (
    "canest/tire.py",
    "canest/estimators/adaptive_smo.py",
    "canest/estimators/tire_learning.py",
    "canest/estimators/smo.py",
    "canest/estimators/forces.py",
    "canest/estimators/preprocess.py",
    "canest/estimators/observability.py",
    "canest/estimators/runner.py",
    "canest/estimators/offsets.py",
    "canest/estimators/bicycle.py",
    "canest/estimators/linear_kf.py",
    "canest/estimators/kinematic.py",
)

MANIFEST = "COMPILED.json"


class BuildError(Exception):
    """A missing tool or a failed compile: reported as one line."""


def _source_digests(root: Path) -> dict[str, str]:
    package = root / "canest"
    return {
        str(path.relative_to(root)): hashlib.sha256(path.read_bytes()).hexdigest()
        for path in sorted(package.rglob("*"))
        if path.is_file() and "__pycache__" not in path.parts and not path.name.endswith(".so")
    }


def _require_toolchain() -> None:
    try:
        import mypyc  # noqa: F401
    except ImportError as exc:
        raise BuildError("mypyc is not installed (pip install mypy)") from exc
    compiler = (sysconfig.get_config_var("CC") or "cc").split()[0]
    if shutil.which(compiler) is None:
        raise BuildError(f"no C compiler ({compiler!r} not found): the pure package is unaffected")
    include = Path(sysconfig.get_paths()["include"]) / "Python.h"
    if not include.exists():
        raise BuildError(f"no Python headers ({include} missing; Debian: python3-dev)")


def build(out: Path, modules: tuple[str, ...] = COMPILED_MODULES, quiet: bool = True) -> None:
    """Copy the package to ``out`` and compile ``modules`` in it."""
    _require_toolchain()
    if (out / "canest").resolve() == (REPO / "canest").resolve():
        raise BuildError("the output must not be the source tree")
    if out.exists():
        # only ever replace a previous build, never a directory someone pointed at by mistake
        if any(out.iterdir()) and not (out / MANIFEST).exists():
            raise BuildError(f"{out} exists and holds no previous build ({MANIFEST}): not touched")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    # marks the directory as a build of this tool (a failed one can be rebuilt); no sources
    # recorded, so --check calls it no build until it completes
    (out / MANIFEST).write_text(json.dumps({"complete": False}) + "\n")
    shutil.copytree(
        REPO / "canest", out / "canest", ignore=shutil.ignore_patterns("__pycache__", "*.so")
    )
    command = [
        sys.executable,
        "-m",
        "mypyc",
        "--config-file",
        str(REPO / "pyproject.toml"),
        *modules,
    ]
    # -ffp-contract=off: GCC's default (=fast) may fuse a*b + c into one FMA instruction where
    # the target has one (aarch64, x86-64-v3), rounding once where the interpreter rounds
    # twice: the compiled estimates would then differ from the pure ones in the last bits
    cflags = (os.environ.get("CFLAGS", "") + " -ffp-contract=off").strip()
    env = {**os.environ, "PYTHONPATH": "", "CFLAGS": cflags}
    # mypyc's setup() reads a pyproject.toml in its working directory: there is none in out
    result = subprocess.run(command, cwd=out, capture_output=True, text=True, env=env)
    if not quiet or result.returncode:
        sys.stderr.write(result.stdout[-4000:] + result.stderr[-4000:])
    if result.returncode:
        raise BuildError(f"mypyc failed (exit {result.returncode}); output above")
    shutil.rmtree(out / "build", ignore_errors=True)
    missing = [m for m in modules if not list(out.glob(m.removesuffix(".py") + ".*.so"))]
    if missing:
        raise BuildError(f"mypyc made no extension for {', '.join(missing)}")
    manifest = {
        "python": sys.version.split()[0],
        "mypy": _mypy_version(),
        "compiled": list(modules),
        "sources": _source_digests(REPO),
    }
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")


def _mypy_version() -> str:
    from mypy.version import __version__

    return __version__


def stale_files(out: Path) -> list[str]:
    """Files of the source tree that differ from (or are missing in) the built copy."""
    try:
        recorded = json.loads((out / MANIFEST).read_text())["sources"]
    except (OSError, ValueError, KeyError):
        return ["(no build: " + str(out / MANIFEST) + ")"]
    now = _source_digests(REPO)
    return sorted(
        name for name in recorded.keys() | now.keys() if recorded.get(name) != now.get(name)
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="default: %(default)s")
    parser.add_argument("--check", action="store_true", help="only check the copy is current")
    parser.add_argument("--verbose", action="store_true", help="show mypyc's and gcc's output")
    args = parser.parse_args(argv)
    if args.check:
        stale = stale_files(args.out)
        for name in stale:
            print(f"stale: {name}")
        print("up to date" if not stale else f"{len(stale)} file(s) changed since the build")
        return 1 if stale else 0
    try:
        build(args.out, quiet=not args.verbose)
    except BuildError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"compiled {len(COMPILED_MODULES)} modules into {args.out}")
    print(f"run it with: PYTHONPATH={args.out} canest ...")
    return 0


if __name__ == "__main__":
    sys.exit(main())
