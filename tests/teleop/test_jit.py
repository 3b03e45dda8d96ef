"""teleop.jit: the kernel cache is keyed on every kernel module's source, not only the caller's file
(numba's own key), so an edited or upgraded callee can never leave stale machine code behind."""

from __future__ import annotations

import shutil
from pathlib import Path

from teleop import jit

ROOT = Path(jit.__file__).resolve().parents[1]


def _copy_tree(tmp_path: Path) -> Path:
    for pkg in jit._PACKAGES:
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


def test_fingerprint_changes_with_any_kernel_module_and_only_with_those(tmp_path):
    root = _copy_tree(tmp_path)
    base = jit.kernel_fingerprint(root)
    assert base == jit.kernel_fingerprint(root)  # deterministic
    assert base == jit.kernel_fingerprint(ROOT)  # the same sources anywhere give the same key

    callee = root / "master_station" / "so3_kernels.py"  # called by master_station/core_kernels.py
    text = callee.read_text()
    callee.write_text(text + "\n# edited\n")
    assert jit.kernel_fingerprint(root) != base
    callee.write_text(text)
    assert jit.kernel_fingerprint(root) == base

    plain = root / "teleop" / "inbox.py"  # no kernels: editing it must not throw the cache away
    assert not jit._MARK.search(plain.read_bytes())
    plain.write_text(plain.read_text() + "\n# edited\n")
    assert jit.kernel_fingerprint(root) == base

    user = root / "sim_backend" / "precompile.py"  # uses teleop.jit, defines no kernels
    assert b"teleop.jit" in user.read_bytes() and not jit._MARK.search(user.read_bytes())
    user.write_text(user.read_text() + "\n# edited\n")
    assert jit.kernel_fingerprint(root) == base

    (root / "teleop" / "jit.py").write_text((root / "teleop" / "jit.py").read_text() + "\n# edited\n")
    assert jit.kernel_fingerprint(root) != base  # the compile options are part of the key


def test_fingerprint_changes_with_numba_code_generation_settings(monkeypatch):
    base = jit.kernel_fingerprint()
    monkeypatch.setattr(jit.numba.core.config, "BOUNDSCHECK", 1)  # NUMBA_BOUNDSCHECK=1 while debugging
    assert jit.kernel_fingerprint() != base


def test_project_kernels_cache_under_the_fingerprinted_directory():
    from aerial_station import qp_dense

    kernels = [v for v in vars(qp_dense).values() if hasattr(v, "_cache") and hasattr(v, "py_func")]
    assert kernels
    for k in kernels:
        assert Path(k._cache.cache_path).is_relative_to(jit.CACHE_DIR)
    assert jit.CACHE_DIR.name == jit.CACHE_PREFIX + jit.kernel_fingerprint()



def test_precompile_fills_the_current_cache_and_removes_only_earlier_fingerprints(capsys):
    import argparse

    from sim_backend import precompile

    old = jit.CACHE_DIR.parent / (jit.CACHE_PREFIX + "0123456789abcdef")  # a cache of other kernel sources
    keep = jit.CACHE_DIR.parent / "0123456789abcdef"  # not ours (a shared NUMBA_CACHE_DIR): left alone
    for d in (old, keep):
        (d / "sub").mkdir(parents=True, exist_ok=True)
    try:
        assert precompile._cmd(argparse.Namespace()) == 0
        assert not old.exists() and keep.exists() and jit.CACHE_DIR.is_dir()
        assert any(jit.CACHE_DIR.rglob("*.nbi"))  # the kernels' index files are in the current cache
        assert "removed 1 cache" in capsys.readouterr().out
    finally:
        shutil.rmtree(keep, ignore_errors=True)
