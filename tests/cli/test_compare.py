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
