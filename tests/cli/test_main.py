"""The small things users expect from the command line: suggestions for misspelled options,
no silent overwrite, radians said plainly, tidy JSON, readable help, a merge that says what it
waits for, and outputs git ignores."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxfdi.cli import main
from jaxfdi.cli.kinematics import tidy

ROOT = Path(__file__).resolve().parents[1]


def test_a_misspelled_option_suggests_the_right_one(capsys):
    with pytest.raises(SystemExit) as info:
        main(["demo", "--senarios", "10"])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "--senarios (did you mean --scenarios?)" in err and "usage: jaxfdi demo" in err
    with pytest.raises(SystemExit):
        main(["sweep", "x.toml", "--merge-onyl"])
    assert "did you mean --merge-only?" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["reach", "--target", "1", "1", "--zzzz"])
    err = capsys.readouterr().err
    assert "unrecognized arguments: --zzzz" in err and "did you mean" not in err  # nothing close


def test_demo_does_not_overwrite_earlier_results_without_force(tmp_path, capsys):
    out = tmp_path / "demo"
    argv = ["demo", "--scenarios", "8", "--steps", "100", "--chunks", "1", "--no-plots", "--no-supervisor", "--out", str(out)]
    assert main(argv) == 0
    before = (out / "summary.json").read_bytes()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "already holds demo results" in err and "--force" in err
    assert (out / "summary.json").read_bytes() == before  # untouched
    assert main([*argv, "--force", "--seed", "3"]) == 0
    assert (out / "summary.json").read_bytes() != before


def test_lock_angles_are_radians_and_degree_looking_ones_say_so(capsys):
    code = main(["reach", "--target", "1", "1", "--lock", "3=30"])
    err = capsys.readouterr().err
    assert code == 2 and "30 degrees is inside" in err and "--degrees" in err
    assert main(["reach", "--target", "1", "1", "--lock", "3=30", "--degrees", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["blocked"] == {"3": 30.0}
    assert main(["reach", "--target", "1", "1", "--lock", "3=7"]) == 2  # 7 deg is in, 7 rad is not: still said
    assert "degrees" in capsys.readouterr().err
    assert main(["reach", "--target", "1", "1", "--lock", "3=200"]) == 2  # neither: the plain limit message
    err = capsys.readouterr().err
    assert "outside its limits" in err and "degrees is inside" not in err


def test_json_floats_are_rounded_sensibly(capsys):
    assert tidy({"a": 29.999999999999996, "b": [0.1 + 0.2, np.float64(1 / 3)], "c": "x", "d": None}) == {
        "a": 30.0,
        "b": [0.3, 0.333333333333],
        "c": "x",
        "d": None,
    }
    assert main(["reach", "--target", "1", "1", "--lock", "3=30", "--degrees", "--json"]) == 0
    text = capsys.readouterr().out
    assert "9999999" not in text and "0000000" not in text


def test_sweep_help_shows_percent_once():
    text = subprocess.run([sys.executable, "-m", "jaxfdi.cli", "sweep", "--help"], capture_output=True, text=True, check=True).stdout
    assert "i % N" in text and "%%" not in text


def test_merge_wait_says_what_it_waits_for(tmp_path, capsys):
    cfg = tmp_path / "s.toml"
    cfg.write_text("[sweep]\nsamples = 4\nsteps = 100\nchunk_size = 4\n[scenario]\nfault = [[0, 1, 0], [1, 0, 1]]\n")
    code = main(
        ["sweep", str(cfg), "--out", str(tmp_path / "o"), "--num-processes", "2", "--process-id", "0", "--merge-timeout", "0.5", "--no-plots", "--no-progress"]
    )
    out, err = capsys.readouterr()
    assert code == 2 and "waiting up to 0.5 s for the other 1 process(es): 1 of 2 chunks to go" in out
    assert "still missing after 0.5 s" in err


def test_git_ignores_the_default_outputs():
    listed = ["jaxfdi_demo/x", "sweep_results/x", "jaxfdi_tuned.json", "zones.png", "jaxfdi_sensitivity/x"]
    proc = subprocess.run(["git", "check-ignore", *listed], cwd=ROOT, capture_output=True, text=True)
    if proc.returncode == 128:
        pytest.skip("not a git checkout")
    assert sorted(proc.stdout.split()) == sorted(listed)


def test_no_unused_pytest_markers():
    text = (ROOT / "pyproject.toml").read_text()
    assert "slow" not in text  # the marker was never used: removed, not kept as a trap


def test_the_compilation_cache_follows_jaxfdi_cache_and_is_documented(tmp_path):
    code = "import os, jax; from jaxfdi.cli.main import enable_compilation_cache; enable_compilation_cache(); print(jax.config.jax_compilation_cache_dir)"
    env = dict(__import__("os").environ, JAXFDI_CACHE=str(tmp_path / "cache"), JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout.strip()
    assert out == str(tmp_path / "cache") and (tmp_path / "cache").is_dir()
    readme = (ROOT / "README.md").read_text()
    assert "JAXFDI_CACHE" in readme and "~/.cache/jaxfdi/xla" in readme and "rm -rf ~/.cache/jaxfdi/xla" in readme


def test_gpu_installation_is_documented_with_an_extra():
    import tomllib

    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert any(d.startswith("jax[cuda") for d in extras["cuda"])
    readme = (ROOT / "README.md").read_text()
    assert "pip install -e '.[cuda]'" in readme and "has not been run on a GPU" in readme


def test_zones_figure_has_a_title_a_legend_and_the_lock(tmp_path, monkeypatch, capsys):
    from jaxfdi.cli import kinematics

    seen = {}
    save = kinematics.save_figure

    def spy(fig, path, **kw):
        ax = fig.axes[0]
        seen.update(title=ax.get_title(), legend=[t.get_text() for t in ax.get_legend().get_texts()])
        return save(fig, path, **kw)

    monkeypatch.setattr(kinematics, "save_figure", spy)
    assert main(["zones", "--lock", "3=0", "--grid", "40", "--out", str(tmp_path / "z.png")]) == 0
    assert "J3 blocked at 0 rad" in seen["title"]
    assert seen["legend"] == ["zone 0: no joint blocked", "fault zone: J3 blocked at 0 rad"]
    assert main(["zones", "--lock", "2=45", "--degrees", "--grid", "40", "--out", str(tmp_path / "z2.png")]) == 0
    assert "J2 blocked at 45 deg" in seen["title"]
