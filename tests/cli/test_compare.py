"""``jaxfdi compare``: the residual generators side by side, the table, the numbers and the figure,
and bad input refused."""

import jaxfdi


def test_compare_command_writes_the_table_the_numbers_and_the_figure(tmp_path, capsys):
    import json

    from jaxfdi.cli import main

    out = tmp_path / "cmp"
    args = ["compare", "--generators", "observer,parity", "--runs", "14", "--fault-free", "8", "--sensor-runs", "8", "--curve-runs", "7", "--steps", "900"]
    assert main([*args, "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    data = json.loads((out / "compare.json").read_text())
    assert set(data["candidates"]) == {"observer", "parity"} and (out / "compare.png").stat().st_size > 0
    assert "| observer |" in printed and (out / "compare.md").read_text().strip() in printed
    small = jaxfdi.simulate(jaxfdi.sample_scenarios(2, seed=0), n_steps=50)
    assert set(data["candidates"]["observer"]) == set(jaxfdi.tuning.compare.COMPARE_COLUMNS) | set(jaxfdi.tuning.hard_statistics(small, small))
    parity = data["candidates"]["parity"]
    assert parity["generator"] == "parity" and len(parity["curve"]["factor"]) == 25 and parity["cost_vs_observer"] > 0
    for bad, msg in (
        (["--generators", "luenberger"], "unknown residual generator 'luenberger'"),
        (["--params", "tuned"], "LABEL=FILE"),
        (["--runs", "0"], "n_faulty"),
        (["--params", f"x={tmp_path / 'missing.json'}"], "missing.json"),
    ):
        assert main(["compare", *bad, "--out", str(tmp_path / "bad"), "--no-progress"]) == 2
        assert msg in capsys.readouterr().err


def test_compare_stops_on_a_signal_keeps_the_finished_candidates_and_resumes(tmp_path, capsys, monkeypatch):
    import json
    import os
    import shlex
    import signal
    import threading

    from jaxfdi.cli import compare as compare_cli
    from jaxfdi.cli import main

    args = ["compare", "--generators", "observer,parity", "--runs", "14", "--fault-free", "8", "--sensor-runs", "8", "--curve-runs", "7", "--steps", "900"]
    args += ["--no-timing", "--no-figure", "--no-progress"]
    assert main([*args, "--out", str(tmp_path / "straight")]) == 0
    capsys.readouterr()

    class Bar:  # the progress bar's stand-in: a real SIGINT once the first candidate is done
        def __init__(self, *a, **k):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return None

        def __call__(self, done, total, info):
            if done == 1:
                assert threading.current_thread() is threading.main_thread()  # else no handler: the signal would end the test run
                os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(compare_cli, "Bar", Bar)
    out = tmp_path / "cmp"
    assert main([*args, "--out", str(out)]) == 130
    text = capsys.readouterr().out
    assert f"stopped by SIGINT: 1 of 2 candidates compared, kept in {out / 'compare.partial.json'}" in text
    assert not (out / "compare.json").exists()
    monkeypatch.undo()
    assert main([*args, "--out", str(out)]) == 2  # the partial file is not overwritten silently
    assert "continue it with --resume" in capsys.readouterr().err
    assert main([*args, "--runs", "15", "--out", str(out), "--resume"]) == 2  # nor resumed by another comparison
    assert "holds another comparison" in capsys.readouterr().err
    resume = shlex.split(text.split("continue with: ")[1].strip())
    assert resume[-1] == "--resume" and main(resume[1:]) == 0
    assert "1 kept from" in capsys.readouterr().out and not (out / "compare.partial.json").exists()
    a, b = (json.loads((d / "compare.json").read_text()) for d in (tmp_path / "straight", out))
    assert a == b  # the resumed comparison is the one never stopped, number for number
