"""tools/build_compiled.py: the opt-in mypyc copy of the tick path, and the pure package beside it.

Without a C compiler the tool stops with one line and touches nothing; it never
overwrites a directory that is not a previous build; a copy whose sources
changed is reported stale. Where mypyc and a compiler are present, the
compiled copy gives every estimator's estimates bit for bit as the pure
package does (the pure package is what every other test runs).
"""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parents[1]
BENCH = REPO / "benchmarks" / "bench_compiled.py"


def _load(name: str, path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def tool() -> ModuleType:
    return _load("build_compiled", REPO / "tools" / "build_compiled.py")


def test_the_source_tree_holds_no_compiled_module() -> None:
    # an extension module next to its .py would be imported instead of it (and go stale)
    assert sorted((REPO / "canest").rglob("*.so")) == []
    assert sorted(REPO.glob("*__mypyc*")) == []


def test_without_a_c_compiler_it_stops_with_one_line_and_builds_nothing(
    tool: ModuleType, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    monkeypatch.setattr(tool.shutil, "which", lambda name: None)
    out = tmp_path / "compiled"
    assert tool.main(["--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: no C compiler") and err.count("\n") == 1
    assert not out.exists()


def test_it_never_replaces_a_directory_that_is_not_a_previous_build(
    tool: ModuleType, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(tool, "_require_toolchain", lambda: None)
    (tmp_path / "precious.txt").write_text("keep me")
    with pytest.raises(tool.BuildError, match="holds no previous build"):
        tool.build(tmp_path)
    assert (tmp_path / "precious.txt").read_text() == "keep me"
    with pytest.raises(tool.BuildError, match="source tree"):
        tool.build(REPO)


def test_the_c_compiler_may_not_fuse_multiply_adds(
    tool: ModuleType, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # an FMA rounds once where the interpreter rounds twice: with GCC's default contraction
    # and -march=native on this VM's CPU the compiled estimates differed from the pure ones
    runs: list[dict] = []

    def fake_mypyc(command, **kwargs):  # type: ignore[no-untyped-def]
        runs.append(kwargs["env"])
        return subprocess.CompletedProcess(command, 1, "", "")

    monkeypatch.setattr(tool, "_require_toolchain", lambda: None)
    monkeypatch.setattr(tool.subprocess, "run", fake_mypyc)
    monkeypatch.setenv("CFLAGS", "-march=native")
    with pytest.raises(tool.BuildError, match="mypyc failed"):
        tool.build(tmp_path / "compiled")
    assert runs[0]["CFLAGS"].split() == ["-march=native", "-ffp-contract=off"]
    # a failed build is no build, and may be built again
    assert tool.main(["--check", "--out", str(tmp_path / "compiled")]) == 1
    with pytest.raises(tool.BuildError, match="mypyc failed"):
        tool.build(tmp_path / "compiled")


def test_a_copy_whose_sources_changed_is_stale(tool: ModuleType, tmp_path: Path) -> None:
    assert tool.stale_files(tmp_path) == [f"(no build: {tmp_path / tool.MANIFEST})"]
    sources = tool._source_digests(REPO)
    (tmp_path / tool.MANIFEST).write_text(json.dumps({"sources": sources}))
    assert tool.stale_files(tmp_path) == []
    sources["canest/tire.py"] = "0" * 64
    (tmp_path / tool.MANIFEST).write_text(json.dumps({"sources": sources}))
    assert tool.stale_files(tmp_path) == ["canest/tire.py"]
    assert tool.main(["--check", "--out", str(tmp_path)]) == 1


def _toolchain_missing() -> str | None:
    if importlib.util.find_spec("mypyc") is None:
        return "mypyc is not installed"
    if shutil.which((sysconfig.get_config_var("CC") or "cc").split()[0]) is None:
        return "no C compiler"
    if not (Path(sysconfig.get_paths()["include"]) / "Python.h").exists():
        return "no Python headers"
    return None


@pytest.mark.slow
@pytest.mark.skipif(_toolchain_missing() is not None, reason=str(_toolchain_missing()))
def test_the_compiled_copy_gives_the_pure_estimates_bit_for_bit(
    tool: ModuleType, tmp_path: Path
) -> None:
    from canest.estimators import REGISTRY

    out = tmp_path / "compiled"
    tool.build(out)
    assert tool.stale_files(out) == []
    assert sorted(p.name.split(".")[0] for p in (out / "canest").rglob("*.so")) == sorted(
        Path(m).stem for m in tool.COMPILED_MODULES
    )
    # the benchmark checks it runs a pure and a compiled copy, and compares their estimates
    bench = subprocess.run(
        [sys.executable, str(BENCH), "--compiled", str(out), "--rounds", "1", "--steps", "300"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert bench.returncode == 0, bench.stdout + bench.stderr
    assert "estimates bit-identical" in bench.stdout
    rows = [line.split()[0] for line in bench.stdout.splitlines() if "step()" in line]
    assert rows == list(REGISTRY)
