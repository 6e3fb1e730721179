"""libLLVM discovery: the version comes from the library itself, an unusable one is one clear
sentence, and the import order of drjit and nmcompare never ends in an abort."""

from __future__ import annotations

import glob
import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO, scene_dict

from nmcompare.core import llvm
from nmcompare.core.errors import UserError
from nmcompare.core.llvm import ENV_VAR, MIN_VERSION, find_libllvm, inspect, version_from_name
from nmcompare.data import ROOT as DATA

STOCK_LLVM_15 = "/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1"
STOCK_LLVM_14 = "/usr/lib/x86_64-linux-gnu/libLLVM-14.so.1"
GOOD = sorted(glob.glob(os.path.join(sys.prefix, "lib", "libLLVM.so.*")))
GOOD = GOOD[0] if GOOD else None  # the karellen-llvm-core wheel's library

needs_15 = pytest.mark.skipif(not os.path.exists(STOCK_LLVM_15), reason="needs stock libLLVM 15")
needs_14 = pytest.mark.skipif(not os.path.exists(STOCK_LLVM_14), reason="needs stock libLLVM 14")
needs_good = pytest.mark.skipif(GOOD is None, reason="needs karellen-llvm-core in sys.prefix/lib")


def link(path: Path, target) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.symlink_to(target)
    return path


def fake_elf(path: Path, soname: str) -> Path:
    """A minimal 64-bit little-endian ELF holding only `.dynstr` and a `.dynamic` with a SONAME."""
    dynstr = b"\0" + soname.encode() + b"\0"
    dynamic = struct.pack("<qQqQ", 14, 1, 0, 0)  # DT_SONAME -> offset 1, DT_NULL
    shoff = 64 + len(dynstr) + len(dynamic)
    header = b"\x7fELF\x02\x01\x01" + bytes(9)
    header += struct.pack("<HHIQQQIHHHHHH", 3, 62, 1, 0, 0, shoff, 0, 64, 0, 0, 64, 3, 0)
    sections = bytes(64)  # the null section
    sections += struct.pack("<IIQQQQIIQQ", 0, 3, 0, 0, 64, len(dynstr), 0, 0, 1, 0)
    sections += struct.pack("<IIQQQQIIQQ", 0, 6, 0, 0, 64 + len(dynstr), len(dynamic), 1, 0, 8, 16)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(header + dynstr + dynamic + sections)
    return path


@pytest.mark.parametrize(
    ("name", "version"),
    [
        ("libLLVM-19.so.1", 19),
        ("libLLVM.so.23.1", 23),
        ("libLLVM-17.so", 17),
        ("libLLVM.19.dylib", 19),
        ("libLLVM.so", None),
    ],
)
def test_version_from_soname(name, version):
    assert version_from_name(name) == version


def test_soname_is_read_from_the_file_not_its_name(tmp_path):
    lib = inspect(fake_elf(tmp_path / "libLLVM.so", "libLLVM-17.so.1"))
    assert (lib.version, lib.evidence) == (17, "SONAME libLLVM-17.so.1")
    lying = inspect(fake_elf(tmp_path / "libLLVM-19.so.1", "libLLVM-15.so.1"))
    assert lying.version == 15 and not lying.usable


@needs_15
def test_link_to_stock_llvm_15_is_read_as_15(tmp_path):
    lib = inspect(link(tmp_path / "libLLVM.so", STOCK_LLVM_15))
    assert lib.path == Path(os.path.realpath(STOCK_LLVM_15))
    assert lib.version == 15 and lib.evidence == "symbol version LLVM_15"
    with pytest.raises(UserError, match=r"libLLVM\.so \(-> .*libLLVM-15\.so\.1\) is LLVM 15"):
        find_libllvm({ENV_VAR: str(tmp_path / "libLLVM.so")})


@needs_15
def test_subprocess_probe_sees_no_llvm_get_version_in_15(tmp_path):
    lib = llvm.probe_version(link(tmp_path / "libLLVM.so", STOCK_LLVM_15))
    assert lib.version is None and "no LLVMGetVersion" in lib.evidence
    text = tmp_path / "libLLVM-20.so"
    text.write_text("not a library")
    assert inspect(text).evidence.startswith("not a loadable library")
    with pytest.raises(UserError, match="is not a loadable library"):
        find_libllvm({ENV_VAR: str(text)})


@needs_good
def test_link_to_good_library_resolves_to_the_file(tmp_path):
    """The wheel's library loads its libc++ through $ORIGIN: drjit must be given the file."""
    path = link(tmp_path / "libLLVM.so", GOOD)
    assert find_libllvm({ENV_VAR: str(path)}) == Path(os.path.realpath(GOOD))
    read, asked = inspect(path), llvm.probe_version(path)
    assert read.version == asked.version >= MIN_VERSION  # ELF records agree with LLVMGetVersion


@needs_good
@needs_15
def test_environment_wheel_first_and_system_names_checked(tmp_path):
    system = tmp_path / "system"
    link(system / "libLLVM-15.so.1", STOCK_LLVM_15)
    link(system / "libLLVM-19.so.1", STOCK_LLVM_15)  # a name that lies
    with pytest.raises(UserError, match=f"No libLLVM {MIN_VERSION} or newer.*karellen-llvm-core"):
        find_libllvm({}, prefixes=[], system_dirs=[str(system)])
    link(tmp_path / "venv" / "lib" / "libLLVM.so.23.1", GOOD)
    found = find_libllvm({}, prefixes=[str(tmp_path / "venv")], system_dirs=[str(system)])
    assert found == Path(os.path.realpath(GOOD))


def test_newest_usable_system_library(tmp_path):
    system = tmp_path / "system"
    fake_elf(system / "libLLVM-15.so.1", "libLLVM-15.so.1")
    fake_elf(system / "libLLVM-17.so.1", "libLLVM-17.so.1")
    want = fake_elf(system / "libLLVM.so", "libLLVM.so.19.1")
    assert find_libllvm({}, prefixes=[], system_dirs=[str(system)]) == want


@needs_14
def test_environment_variable_naming_llvm_14_is_refused(tmp_path):
    with pytest.raises(UserError, match=r"is LLVM 14 .*, but Dr\.Jit needs LLVM 16"):
        find_libllvm({ENV_VAR: STOCK_LLVM_14})
    with pytest.raises(UserError, match="is not a file"):
        find_libllvm({ENV_VAR: str(tmp_path / "missing.so")})


def clean_env(**extra) -> dict:
    """This process's environment without the DRJIT_LIBLLVM_PATH `import nmcompare` set here."""
    env = {k: v for k, v in os.environ.items() if k != ENV_VAR}
    env["PYTHONPATH"] = str(REPO)
    return dict(env, **extra)


@needs_15
@pytest.mark.parametrize("how", ["file", "link"])
def test_cli_with_llvm_15_exits_cleanly_instead_of_aborting(tmp_path, how):
    """The real trap: LLVM 15 would abort the process at the first render."""
    given = STOCK_LLVM_15 if how == "file" else link(tmp_path / "libLLVM.so", STOCK_LLVM_15)
    proc = subprocess.run(
        [sys.executable, "-m", "nmcompare", "render", DATA / "scenes" / "cube.yaml", "--out",
         tmp_path / "out"],
        capture_output=True, text=True, env=clean_env(DRJIT_LIBLLVM_PATH=str(given)), cwd=REPO,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "LLVM 15" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


ORDER_SCRIPT = """
import sys
for name in sys.argv[2].split(","):
    __import__(name)
import drjit
print("drjit-llvm", drjit.detail.llvm_version()[0], flush=True)
from nmcompare.scene.config import load_config
from nmcompare.core.errors import UserError
from nmcompare.rendering.renderer import render
try:
    result = render(load_config(sys.argv[1]))
except UserError as err:
    print("UserError:", err)
    raise SystemExit(3)
print("rendered", result.modes["flat"].radiance.shape)
"""


def run_order(write_scene, first: str, **env) -> tuple[subprocess.CompletedProcess, int]:
    """Import `first` (comma-separated modules), then nmcompare, and render a tiny scene."""
    camera = dict(scene_dict()["camera"], width=8, height=8)
    scene = write_scene(scene_dict(camera=camera, modes=["flat"], render={"spp": 1}))
    proc = subprocess.run(
        [sys.executable, "-c", ORDER_SCRIPT, str(scene), first],
        capture_output=True, text=True, env=clean_env(**env), cwd=REPO, timeout=300,
    )  # fmt: skip
    assert proc.returncode != -6, proc.stderr[-2000:]  # never SIGABRT
    return proc, int(proc.stdout.split("drjit-llvm ")[1].split()[0])


def test_mitsuba_imported_first_renders_or_says_import_nmcompare_first(write_scene):
    """On the stock image drjit's own search finds libLLVM 15: the clear error. Where it
    finds 16 or newer, the render goes ahead."""
    proc, drjit_llvm = run_order(write_scene, "mitsuba")
    if drjit_llvm >= MIN_VERSION:
        assert proc.returncode == 0 and "rendered (8, 8, 3)" in proc.stdout
    else:
        assert proc.returncode == 3
        assert "`import nmcompare` before drjit and mitsuba" in proc.stdout
        assert f"LLVM {drjit_llvm}" in proc.stdout or "backend is off" in proc.stdout


@needs_15
def test_environment_forcing_llvm_15_before_drjit_is_one_clear_error(write_scene, tmp_path):
    proc, drjit_llvm = run_order(
        write_scene, "drjit", DRJIT_LIBLLVM_PATH=str(link(tmp_path / "libLLVM.so", STOCK_LLVM_15))
    )
    assert drjit_llvm == 15 and proc.returncode == 3
    message = proc.stdout.split("UserError: ")[1]
    assert "uses LLVM 15" in message and "libLLVM.so (-> " in message
    assert "`import nmcompare` before drjit" in message and len(message.splitlines()) == 1


@needs_good
def test_drjit_first_with_a_usable_llvm_renders(write_scene):
    proc, drjit_llvm = run_order(write_scene, "drjit", DRJIT_LIBLLVM_PATH=GOOD)
    assert drjit_llvm >= MIN_VERSION
    assert proc.returncode == 0 and "rendered (8, 8, 3)" in proc.stdout, proc.stdout


@needs_good
def test_import_nmcompare_sets_the_path_without_importing_drjit(tmp_path):
    """`import nmcompare` before drjit is the fix; a link the user gave becomes its file."""
    code = (
        "import os, sys, nmcompare; print('drjit' in sys.modules, os.environ[sys.argv[1]]);"
        "import drjit; print(drjit.detail.llvm_version()[0])"
    )
    for env in ({}, {ENV_VAR: str(link(tmp_path / "libLLVM.so", GOOD))}):
        proc = subprocess.run(
            [sys.executable, "-c", code, ENV_VAR],
            capture_output=True,
            text=True,
            env=clean_env(**env),
        )
        imported, path, version = proc.stdout.split()
        assert imported == "False" and inspect(path).usable and Path(path).resolve() == Path(path)
        assert int(version) == inspect(path).version


@pytest.mark.skipif(bool(llvm.candidates(prefixes=[])), reason="this system has a usable libLLVM")
def test_cli_without_any_usable_llvm_is_one_sentence(tmp_path):
    """As on a machine without the wheel: nothing under sys.prefix, only the system's files."""
    code = (
        "import sys; sys.prefix = sys.argv[1]; import nmcompare.cli as cli;"
        "sys.exit(cli.main(['render', sys.argv[2], '--out', sys.argv[3]]))"
    )
    args = [tmp_path / "empty", DATA / "scenes" / "cube.yaml", tmp_path / "out"]
    proc = subprocess.run(
        [sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True,
        env=clean_env(), cwd=REPO,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    output = (proc.stdout + proc.stderr).strip()
    assert len(output.splitlines()) == 1 and "Traceback" not in output
    assert f"No libLLVM {MIN_VERSION} or newer" in output and "karellen-llvm-core" in output
    assert not (tmp_path / "out").exists()
