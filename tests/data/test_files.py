"""``jaxfdi.data.files``: CSV and NPZ recordings as documented, a folder as one batch, and every
kind of bad file refused with its name and what is wrong."""

import numpy as np
import pytest

from jaxfdi import io
from jaxfdi.data import csv_columns, from_columns, load_recording, load_recordings, npz_columns, recording_columns, recording_paths

DT = 0.002
HEADER = "t [s],u1 [V],u2 [V],y1 [rad],y2 [deg],xg [m],yg [m]"


def csv_text(n=20, header=HEADER):
    rows = [f"{i * DT:.6f},{0.5 * i},{-0.25 * i},{0.01 * i},{1.0 * i},0.3,{0.001 * i}" for i in range(n)]
    return "# logged by the arm's controller\n" + header + "\n" + "\n".join(rows) + "\n"


def test_a_documented_csv_loads_with_units(tmp_path):
    path = tmp_path / "run.csv"
    path.write_text(csv_text())
    rec = load_recording(path)
    i = np.arange(20)
    assert rec.source == str(path) and rec.dt == pytest.approx(DT, rel=1e-9)
    np.testing.assert_allclose(rec.u, np.c_[0.5 * i, -0.25 * i])
    np.testing.assert_allclose(rec.y, np.c_[0.01 * i, np.deg2rad(1.0 * i)], rtol=1e-15)
    np.testing.assert_allclose(rec.x_g, np.c_[np.full(20, 0.3), 0.001 * i])
    assert rec.tau is None and rec.fault is None


def test_csv_and_npz_written_by_jaxfdi_io_read_back_the_same(tmp_path):
    src = tmp_path / "run.csv"
    src.write_text(csv_text())
    rec = load_recording(src)
    cols = recording_columns(rec)
    again = [load_recording(io.save_csv(tmp_path / "again.csv", cols)), load_recording(io.save_npz(tmp_path / "again.npz", **cols))]
    for back in again:
        for name in ("t", "y", "u", "x_g"):
            np.testing.assert_array_equal(getattr(back, name), getattr(rec, name), err_msg=name)


def test_a_folder_of_logs_is_one_padded_batch(tmp_path):
    (tmp_path / "b.csv").write_text(csv_text(30))
    (tmp_path / "a.csv").write_text(csv_text(20))
    io.save_npz(tmp_path / "c.npz", **recording_columns(load_recording(tmp_path / "a.csv")))
    (tmp_path / "notes.txt").write_text("not a recording")
    batch = load_recordings(tmp_path)
    assert batch.source == tuple(str(tmp_path / n) for n in ("a.csv", "b.csv", "c.npz"))
    np.testing.assert_array_equal(batch.mask.sum(axis=1), [20, 30, 20])
    np.testing.assert_array_equal(batch.y[0], batch.y[2])
    assert recording_paths([tmp_path / "a.csv", tmp_path / "a.csv"]) == [tmp_path / "a.csv"]


def test_mismatched_joint_counts_across_a_folder_name_the_file(tmp_path):
    (tmp_path / "a.csv").write_text(csv_text())
    three = {"t": np.arange(10) * DT} | {f"{k}{j}": np.zeros(10) for k in "uy" for j in (1, 2, 3)}
    io.save_npz(tmp_path / "b.npz", **three)
    with pytest.raises(ValueError, match=rf"^{tmp_path / 'b.npz'}: 3 joints, but {tmp_path / 'a.csv'} has 2"):
        load_recordings(tmp_path)


@pytest.mark.parametrize(
    "text, message",
    [
        ("", "the file is empty"),
        ("  \n\n", "the file is empty"),
        ("# only a comment\n", "only comments, no header row"),
        (HEADER + "\n", "a header row and no samples"),
        (csv_text()[:-12], r"line 22 has 5 fields, the header 7 \(a truncated or damaged file\?\)"),
        (csv_text().replace("0.3,0.005", "0.3,abc"), r"line 8, column 'yg \[m\]': 'abc' is not a number"),
        (csv_text(header=HEADER.replace("y2 [deg]", "y2 [grad]")), r"column 'y2 \[grad\]' has unknown unit 'grad'"),
        (csv_text(header=HEADER.replace("u2 [V]", "w2")), r"unknown column 'w2'"),
        (csv_text(header=HEADER.replace("u2 [V]", "tau2")), "missing column u2"),
        (csv_text().replace("\n0.006000,", "\nnan,"), r"column 't \[s\]' has nan at sample 3 \(counting from 0\)"),
        (csv_text().replace("0.006000,", "0.004000,"), r"time repeats 0\.004 s at sample 3"),
    ],
)
def test_bad_csv_files_are_refused_naming_the_file(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=f"^{path}: {message}"):
        load_recording(path)


def test_bad_npz_files_and_paths(tmp_path):
    good = io.save_npz(tmp_path / "good.npz", **csv_columns_of(tmp_path))
    raw = good.read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match=f"^{cut}: truncated or not an NPZ file"):
        load_recording(cut)
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match=f"^{empty}: the file is empty"):
        load_recording(empty)
    two_d = io.save_npz(tmp_path / "2d.npz", t=np.arange(5.0), y1=np.zeros((5, 2)), u1=np.zeros(5))
    with pytest.raises(ValueError, match=r"column 'y1' must be one number per sample, got float64 of shape \(5, 2\)"):
        load_recording(two_d)
    with pytest.raises(ValueError, match=f"^{tmp_path / 'nope.csv'}: no such file"):
        load_recording(tmp_path / "nope.csv")
    (tmp_path / "x.json").write_text("{}")
    with pytest.raises(ValueError, match="unknown kind of recording"):
        load_recording(tmp_path / "x.json")
    (tmp_path / "sub").mkdir()
    with pytest.raises(ValueError, match="a folder with no recordings"):
        load_recordings(tmp_path / "sub")
    assert set(npz_columns(good)) == {"t", "u1", "y1"}


def csv_columns_of(tmp_path):
    path = tmp_path / "one.csv"
    path.write_text("t,u1,y1\n0,1,2\n0.001,1,2\n0.002,1,2\n")
    cols = csv_columns(path)
    assert from_columns(cols, "one").dt == pytest.approx(1e-3)
    return cols


def test_the_fast_csv_path_gives_the_bits_of_the_careful_one(tmp_path):
    # plain numbers (exponents, 17 digits) go through numpy.loadtxt, quoted ones through the csv
    # module: the same float64 bits either way, those of the numbers written
    rng = np.random.default_rng(3)
    values = rng.standard_normal((50, 3)) * 10.0 ** rng.integers(-8, 8, (50, 3))
    plain = "t,u1,y1\n" + "\n".join(",".join(repr(float(v)) for v in row) for row in values) + "\n"
    quoted = "t,u1,y1\n" + "\n".join(",".join(f'"{float(v)!r}"' for v in row) for row in values) + "\n"
    (tmp_path / "plain.csv").write_text(plain)
    (tmp_path / "quoted.csv").write_text(quoted)
    a, b = csv_columns(tmp_path / "plain.csv"), csv_columns(tmp_path / "quoted.csv")
    for j, name in enumerate(("t", "u1", "y1")):
        assert a[name].tobytes() == b[name].tobytes() == values[:, j].tobytes()
