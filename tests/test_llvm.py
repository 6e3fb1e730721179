"""libLLVM discovery: a usable library is found, an unusable one is one clear sentence."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from conftest import REPO

from nmcompare.errors import UserError
from nmcompare.llvm import MIN_VERSION, find_libllvm, library_version


@pytest.mark.parametrize(
    ("name", "version"),
    [
        ("/usr/lib/x86_64-linux-gnu/libLLVM-19.so.1", 19),
        ("/venv/lib/libLLVM.so.23.1", 23),
        ("/usr/lib/x86_64-linux-gnu/libLLVM-14.0.6.so.1", 14),
        ("/usr/lib/llvm-17/lib/libLLVM.so", 17),
        ("/opt/lib/libLLVM.so", None),
    ],
)
def test_version_from_file_name(name, version):
    assert library_version(name) == version


def touch(path):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"")
    return path


def test_prefers_environment_wheel_over_old_system_libraries(tmp_path):
    venv_lib = touch(tmp_path / "venv" / "lib" / "libLLVM.so.23.1")
    system = tmp_path / "system"
    touch(system / "libLLVM-14.so.1")
    touch(system / "libLLVM-15.so.1")
    found = find_libllvm({}, prefixes=[str(tmp_path / "venv")], system_dirs=[str(system)])
    assert found == venv_lib


def test_newest_usable_system_library(tmp_path):
    system = tmp_path / "system"
    touch(system / "libLLVM-15.so.1")
    touch(system / "libLLVM-16.so.1")
    want = touch(system / "libLLVM-19.so.1")
    assert find_libllvm({}, prefixes=[], system_dirs=[str(system)]) == want


def test_only_llvm_14_and_15_is_a_clear_error(tmp_path):
    system = tmp_path / "system"
    touch(system / "libLLVM-14.so.1")
    touch(system / "libLLVM-15.so.1")
    with pytest.raises(UserError, match=f"No libLLVM {MIN_VERSION} or newer.*karellen-llvm-core"):
        find_libllvm({}, prefixes=[], system_dirs=[str(system)])


def test_environment_variable_naming_llvm_15_is_refused(tmp_path):
    old = touch(tmp_path / "libLLVM-15.so.1")
    with pytest.raises(UserError, match=r"is LLVM 15, but Dr\.Jit needs LLVM 16"):
        find_libllvm({"DRJIT_LIBLLVM_PATH": str(old)})
    with pytest.raises(UserError, match="is not a file"):
        find_libllvm({"DRJIT_LIBLLVM_PATH": str(tmp_path / "missing.so")})


STOCK_LLVM_15 = "/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1"


@pytest.mark.skipif(not os.path.exists(STOCK_LLVM_15), reason="needs the stock libLLVM 15")
def test_cli_with_llvm_15_exits_cleanly_instead_of_aborting(tmp_path):
    """The real trap: LLVM 15 would abort the process at the first render."""
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=STOCK_LLVM_15)
    proc = subprocess.run(
        [sys.executable, "-m", "nmcompare.cli", "render", REPO / "scenes" / "cube.yaml", "--out",
         tmp_path / "out"],
        capture_output=True, text=True, env=env,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "LLVM 15" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()
