"""Under scripts/test.sh a skipped test or module is a failure (require_all.py)."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SKIPPING = '''
import pytest
missing = pytest.importorskip("foldsmooth_no_such_module")
'''
SKIP_MARK = '''
import pytest
@pytest.mark.skipif(True, reason="the binary is missing")
def test_needs_binary():
    pass
def test_runs():
    pass
'''


@pytest.mark.parametrize("source", [SKIPPING, SKIP_MARK], ids=["importorskip", "skipif"])
def test_skips_fail_when_everything_is_required(tmp_path, source):
    shutil.copy(Path(__file__).with_name("require_all.py"), tmp_path / "require_all.py")
    (tmp_path / "conftest.py").write_text('pytest_plugins = ["require_all"]\n')
    (tmp_path / "test_it.py").write_text(source)
    (tmp_path / "test_other.py").write_text("def test_other():\n    pass\n")

    def run(require):
        env = {**os.environ, "FOLDSMOOTH_REQUIRE_ALL": require}
        return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
                              capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)

    loose, strict = run("0"), run("1")
    assert loose.returncode == 0 and "skipped" in loose.stdout, loose.stdout
    assert strict.returncode in (1, 2) and "FOLDSMOOTH_REQUIRE_ALL" in strict.stdout, strict.stdout  # failed, collection error


def test_this_run_requires_everything_under_test_sh():
    """scripts/test.sh sets the variable; a run of it that skipped would have failed."""
    text = (Path(__file__).resolve().parents[1] / "scripts" / "test.sh").read_text()
    assert "export FOLDSMOOTH_REQUIRE_ALL=1" in text
