"""Cold starts: what ``facebooth --help`` imports, the packages' lazy surfaces, ``bench startup``.

The import tests are structural (which modules load), not timed: timings are the bench's.
"""

import importlib
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from _checks._lazy import lazy_exports
from facebooth.cli._main import main

ROOT = Path(__file__).resolve().parents[2]

# Each takes a tenth of a second or more to import (seconds together); none is needed to
# parse a command line.
HEAVY = ("sklearn", "scipy", "numba", "cv2", "sqlalchemy", "alembic", "matplotlib", "cryptography")

LAZY_PACKAGES = ("capture", "facebooth.booth")


def _imported_in_fresh_python(code: str) -> set[str]:
    """The modules loaded after running ``code`` in a fresh interpreter.

    Read from ``sys.modules`` rather than ``-X importtime``'s report, which leaves out
    what ``importlib.import_module`` loads (how the commands are registered).
    """
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    code += "\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return set(json.loads(done.stdout.splitlines()[-1]))


def _top_level(modules: set[str]) -> set[str]:
    return {m.split(".")[0] for m in modules}


def test_parsing_the_command_line_imports_nothing_heavy():
    modules = _imported_in_fresh_python(
        "import facebooth.cli._main as m; p = m.build_parser(); "
        "p.parse_args(['identify', 'FRAMESET', '--db', 'x.sqlite'])"
    )
    assert "facebooth.cli.identify" in modules  # the report was read: the commands registered
    assert "facebooth.bench._normals" in modules and "facebooth.evaluate._yaleb" in modules
    assert _top_level(modules) & set(HEAVY) == set()
    # nor the pipeline's own packages (capture gives the default rig's name only)
    assert not {m for m in modules if m.startswith(("reconstruct", "recognition", "gallery_db"))}
    assert {m for m in modules if m.startswith("capture.")} <= {
        "capture._rig",
        "capture._untrusted",
    }
    assert not {"facebooth.booth._booth", "facebooth.booth._walker"} & modules


def test_help_of_every_command_exits_0_without_heavy_imports():
    # --help exits inside argparse; the subprocess's report is complete up to there
    code = (
        "import sys, facebooth.cli._main as m\n"
        "for argv in (['--help'], ['identify', '--help'], ['bench', 'normals', '--help']):\n"
        "    try:\n"
        "        m.main(argv)\n"
        "    except SystemExit as exc:\n"
        "        assert exc.code == 0, argv\n"
    )
    modules = _imported_in_fresh_python(code)
    assert _top_level(modules) & set(HEAVY) == set()
    assert "importlib.metadata" not in modules  # the version is looked up for --version only


def test_the_booths_modules_import_no_plotting_no_scikit_learn_no_renderer():
    # identify needs the pipeline, the descriptor, the matcher and the gallery; not these
    modules = _imported_in_fresh_python("import facebooth.booth._booth, facebooth.cli.identify")
    assert {"facebooth.booth._booth", "recognition._descriptors", "gallery_db._store"} <= modules
    assert _top_level(modules) & {"sklearn", "matplotlib"} == set()
    assert not {m for m in modules if m.startswith("capture._synth")}


@pytest.mark.parametrize("name", LAZY_PACKAGES)
def test_every_public_name_of_a_lazy_package_resolves(name):
    package = importlib.import_module(name)
    assert package.__all__ == sorted(package.__all__) and package.__all__
    assert set(package.__all__) <= set(dir(package))
    for attr in package.__all__:
        value = getattr(package, attr)
        # a public class or function is defined in one of the package's own modules
        home = getattr(value, "__module__", None)
        if home is not None and (isinstance(value, type) or callable(value)):
            assert home.startswith(name + "."), (attr, home)
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        package.no_such_name  # noqa: B018


def test_lazy_exports_import_a_module_on_first_use_only():
    package = "tests.facebooth._lazy_probe"
    sys.modules.pop(package, None)
    sys.modules.pop(package + "._heavy", None)
    probe = importlib.import_module(package)
    assert package + "._heavy" not in sys.modules
    assert probe.__all__ == ["CONSTANT", "function"]
    assert probe.function() == "heavy"
    assert package + "._heavy" in sys.modules
    assert "function" in vars(probe)  # kept: the next use does not go through __getattr__


def test_lazy_exports_refuse_a_name_exported_twice():
    with pytest.raises(ValueError, match="'f' expected once; got it from ._a and ._b"):
        lazy_exports("pkg", {"._a": ("f",), "._b": ("g", "f")})


def test_bench_startup_times_fresh_processes(capsys):
    assert main(["bench", "startup", "--commands", "help", "--repeats", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["commands"]) == {"help"}
    r = out["commands"]["help"]
    assert r["argv"] == ["facebooth", "--help"]
    assert len(r["runs_s"]) == 1 and r["median_s"] == r["min_s"] == r["runs_s"][0]
    # a fresh interpreter takes some time, and a process uses no more CPU than it has
    assert 0 < r["cold_s"] and 0 < r["cpu_median_s"] <= r["median_s"] * os.cpu_count()
    assert r["meets_target"] == (r["median_s"] <= r["target_s"])
    cpu = out["environment"]["cpu"]
    assert cpu["model"] and cpu["llvm_name"] and isinstance(cpu["vector_extensions"], list)


def test_bench_startup_refuses_a_failing_command(tmp_path, capsys):
    argv = ["bench", "startup", "--commands", "identify", "--repeats", "1"]
    assert main([*argv, "--db", str(tmp_path / "none.sqlite"), "--frameset", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "`facebooth identify" in err[0] and "exited with 1" in err[0]
    assert main([*argv, "--db", str(tmp_path / "none.sqlite")]) == 2
    assert "--db and --frameset go together" in capsys.readouterr().err


def _lambertian_calibration(scale: float = 1.0):
    """A 4-light calibration whose shading is Lambertian plus a constant (degree 1)."""
    from reconstruct import Calibration, evaluate_shading, fibonacci_hemisphere

    lights = np.array([[0.5, 0.5, 0.7], [-0.5, 0.5, 0.7], [-0.5, -0.5, 0.7], [0.5, -0.5, 0.7]])
    lights /= np.linalg.norm(lights, axis=1, keepdims=True)
    # monomials of degree 1: [1, x, y, z] in the order of monomial_exponents(1)
    from reconstruct import monomial_exponents

    order = [tuple(e) for e in monomial_exponents(1)]
    coefficients = np.zeros((4, 4))
    coefficients[:, order.index((0, 0, 0))] = 0.2
    for axis in range(3):
        e = [0, 0, 0]
        e[axis] = 1
        coefficients[:, order.index(tuple(e))] = scale * lights[:, axis]
    normals = fibonacci_hemisphere(1500)
    shading = evaluate_shading(coefficients, normals, 1)
    return Calibration(
        rig="test-rig",
        degree=1,
        coefficients=coefficients,
        table_normals=normals,
        table_signatures=shading / np.linalg.norm(shading, axis=1, keepdims=True),
        residuals=np.zeros(4),
        created="2026-12-24T00:00:00",
    )


def test_the_table_cache_stores_then_serves_the_same_table(tmp_path):
    from facebooth.booth._table_cache import table_key, use_cached_table

    first = _lambertian_calibration()
    assert use_cached_table(first, tmp_path) == "stored"
    (path,) = (tmp_path / "tables").iterdir()
    assert path.name == f"{table_key(first)}.npz" and stat.S_IMODE(path.stat().st_mode) == 0o600
    again = _lambertian_calibration()
    assert use_cached_table(again, tmp_path) == "hit"
    intensities = np.array([[0.9, 0.5, 0.3, 0.6], [0.4, 0.4, 0.4, 0.4]])
    got, want = again.table.lookup(intensities), first.table.lookup(intensities)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)
    # another model is another file
    other = _lambertian_calibration(scale=0.8)
    assert table_key(other) != table_key(first)
    assert use_cached_table(other, tmp_path) == "stored"
    assert len(list((tmp_path / "tables").iterdir())) == 2


def test_a_damaged_cache_file_is_rebuilt_and_an_unwritable_folder_warned(tmp_path):
    from facebooth.booth._table_cache import use_cached_table

    assert use_cached_table(_lambertian_calibration(), tmp_path) == "stored"
    (path,) = (tmp_path / "tables").iterdir()
    path.write_bytes(path.read_bytes()[:1000])  # cut short
    assert use_cached_table(_lambertian_calibration(), tmp_path) == "stored"
    assert use_cached_table(_lambertian_calibration(), tmp_path) == "hit"
    blocked = tmp_path / "a-file"
    blocked.write_text("not a folder")
    cal = _lambertian_calibration()
    with pytest.warns(RuntimeWarning, match="cannot be cached in .*a-file"):
        assert use_cached_table(cal, blocked) == "unwritable"
    assert cal.table.lookup(np.array([[0.9, 0.5, 0.3, 0.6]]))[0].shape == (1, 3)
