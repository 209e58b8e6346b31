"""``jaxfdi reach`` / ``jaxfdi zones`` (in-process, so the compiled kernels are shared): radians
said plainly, tidy JSON, the zones figure."""

import json

import numpy as np
import pytest

from jaxfdi import Arm, Lock, forward_kinematics
from jaxfdi.cli import main
from jaxfdi.cli.kinematics import tidy


def run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_reach_json_reachable_with_current(capsys):
    theta = np.array([0.4, 0.7, 0.3])
    x, y = np.asarray(forward_kinematics(Arm(), theta))
    code, out, _ = run(capsys, "reach", "--target", str(x), str(y), "--lock", "1=0.4", "--current", "0.4", "0.7", "0.3", "--json")
    assert code == 0
    d = json.loads(out)
    assert d["reachable"] is True and d["alarm"] is None
    np.testing.assert_allclose(d["point"], [x, y], atol=1e-9)
    np.testing.assert_allclose(d["theta"], theta, atol=1e-9)
    assert d["distance"] < 1e-9 and d["blocked"] == {"1": 0.4}


def test_reach_unreachable_prints_alarm_and_degrees(capsys):
    code, out, _ = run(capsys, "reach", "--target", "2.5", "1.0", "--lock", "3=0", "--degrees")
    assert code == 0
    assert "can't reach the final position" in out and "reachable: no" in out
    code, out, _ = run(capsys, "reach", "--target", "2.5", "1.0", "--lock", "3=0", "--degrees", "--json")
    d = json.loads(out)
    assert d["reachable"] is False and d["alarm"] == "can't reach the final position"
    # nearest point of a J3-blocked-at-0 arm beyond the outer arc: radially on the circle l1+l2+l3
    np.testing.assert_allclose(np.linalg.norm(d["point"]), 2.4, atol=1e-9)
    np.testing.assert_allclose(d["distance"], np.hypot(2.5, 1.0) - 2.4, atol=1e-9)
    assert d["angle_unit"] == "deg" and d["theta"][2] == 0.0


def test_reach_custom_arm_and_limits(capsys):
    code, out, _ = run(capsys, "reach", "--target", "0", "2", "--lengths", "1", "1", "--limits", "0", "3.0", "--json")
    d = json.loads(out)
    assert code == 0 and d["reachable"] is True and len(d["theta"]) == 2
    np.testing.assert_allclose(d["theta"], [np.pi / 2, 0.0], atol=1e-7)


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--target", "nan", "1"], "target must be finite"),
        (["--target", "1", "1", "--lock", "4=0"], r"lock joint must be an integer in \[1, 3\]"),
        (["--target", "1", "1", "--lock", "x=0"], "lock joint must be an integer"),
        (["--target", "1", "1", "--lock", "3"], "JOINT=ANGLE"),
        (["--target", "1", "1", "--lock", "2=100", "--degrees"], "outside its limits"),
        (["--target", "1", "1", "--limits", "0", "1", "2"], "--limits needs 2 or 6"),
        (["--target", "1", "1", "--lengths", "1", "-1", "1"], "arm.lengths = -1 is outside its allowed range"),
        (["--target", "1", "1", "--current", "0", "0"], "--current needs 3"),
    ],
)
def test_reach_bad_input_exit_2(capsys, argv, match):
    code, _, err = run(capsys, "reach", *argv)
    assert code == 2
    assert err.startswith("error: ")
    assert __import__("re").search(match, err), err


def test_zones_writes_png_and_lists_arcs(capsys, tmp_path):
    out_png = tmp_path / "z.png"
    code, out, _ = run(capsys, "zones", "--lock", "1=0", "--grid", "40", "--out", str(out_png), "--json")
    assert code == 0 and out_png.stat().st_size > 1000
    arcs = json.loads(out)["arcs"]
    radii = sorted(round(a["radius"], 6) for a in arcs)
    # zone I (theta_1 = 0): around joint 2 radii |l2 + l3| and |l2 + l3 e^{i pi/2}| = 1; around joint 3 l3 twice
    assert radii == [0.6, 0.6, 1.0, 1.4]
    code, _, err = run(capsys, "zones", "--out", str(tmp_path / "z.jpg"))
    assert code == 2 and "must be a .png" in err
    assert Lock.from_joints({1: 0.0}).mask[0]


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
