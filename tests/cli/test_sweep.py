"""``jaxfdi sweep``: a merge that says what it waits for, and bad rigid settings refused before
anything runs."""

import pytest

from jaxfdi.cli import main


def test_merge_wait_says_what_it_waits_for(tmp_path, capsys):
    cfg = tmp_path / "s.toml"
    cfg.write_text("[sweep]\nsamples = 4\nsteps = 100\nchunk_size = 4\n[scenario]\nfault = [[0, 1, 0], [1, 0, 1]]\n")
    code = main(
        ["sweep", str(cfg), "--out", str(tmp_path / "o"), "--num-processes", "2", "--process-id", "0", "--merge-timeout", "0.5", "--no-plots", "--no-progress"]
    )
    out, err = capsys.readouterr()
    assert code == 2 and "waiting up to 0.5 s for the other 1 process(es): 1 of 2 chunks to go" in out
    assert "still missing after 0.5 s" in err


def test_cli_refuses_bad_rigid_settings(tmp_path, capsys):
    from jaxfdi.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text('[sweep]\nname = "b"\nplant = "rigid"\n[scenario]\npayload = -1.0\n')
    assert main(["sweep", str(bad), "--out", str(tmp_path / "out")]) == 2
    assert "error: scenario.payload" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    with pytest.raises(SystemExit) as exc:  # argparse: an unknown plant
        main(["tune", "--plant", "lagrange"])
    assert exc.value.code == 2 and "invalid choice: 'lagrange'" in capsys.readouterr().err
