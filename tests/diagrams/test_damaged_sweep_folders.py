"""A sweep folder's files damaged (``results.csv`` cut mid-row, a foreign table, binary garbage,
a ``sweep.yaml`` that is not text): every reader raises one RunFolderError naming the file and
what is wrong, as ``load_run`` does for a run folder, and ``limb-mpc plot`` exits 2 with it."""

import csv

import pytest

import limb_mpc
from limb_mpc.cli import main
from limb_mpc.diagrams.run_folder import RunFolderError
from limb_mpc.diagrams.sweep import read_results

pytest.importorskip("pandas", reason="load_sweep needs limb-mpc[analysis] (pandas)")

HEADER = ["point", "index", "variant", "disturbances[0].magnitude", "rms_angle_error_j1",
          "status", "error"]
ROWS = [["0a1b", "0", "known", "2.0", "0.0125", "ok", ""],
        ["9f9f", "1", "known", "8.0", "", "failed", "RuntimeError: a solver crashed"]]
SWEEP = "base: case1\ngrid:\n  disturbances[0].magnitude: [2.0, 8.0]\n  duration: [0.05]\n"


def _sweep_folder(tmp_path):
    folder = tmp_path / "sweep"
    folder.mkdir()
    (folder / "sweep.yaml").write_text(SWEEP)
    with open(folder / "results.csv", "w", newline="", encoding="utf-8") as stream:
        writer = csv.writer(stream)  # the sweep's own dialect
        writer.writerow(HEADER)
        writer.writerows(ROWS)
    return folder


def _readers(folder):
    return {"load_sweep": lambda: limb_mpc.load_sweep(folder),
            "read_results": lambda: read_results(folder)}


def test_an_intact_table_reads(tmp_path):
    folder = _sweep_folder(tmp_path)
    assert len(limb_mpc.load_sweep(folder)) == 2
    assert [row["point"] for row in read_results(folder)] == ["0a1b", "9f9f"]


@pytest.mark.parametrize("damage, problem", [
    (lambda text: text[:-12], "cut mid-row: its last row"),
    (lambda text: text[:-3], "cut mid-row: its last row"),
    (lambda text: "name,age\r\nbob,3\r\n", "not a limb-mpc results table (missing columns "
                                          "point, index, variant, status, error)"),
    (lambda text: "", "empty"),
    (lambda text: text.replace(",ok,", ",okay,"), "row 1: status: must be ok, diverged or "
                                                  "failed, got 'okay'"),
    (lambda text: text.replace("9f9f,1,", "9f9f,one,"), "row 2: index: must be a whole "
                                                       "number, got 'one'"),
])
@pytest.mark.parametrize("reader", ["load_sweep", "read_results"])
def test_a_damaged_table_is_one_error_naming_the_file(tmp_path, damage, problem, reader):
    folder = _sweep_folder(tmp_path)
    path = folder / "results.csv"
    path.write_bytes(damage(path.read_bytes().decode()).encode())
    with pytest.raises(RunFolderError) as raised:
        _readers(folder)[reader]()
    assert str(raised.value).startswith(f"{path}: {problem}")


@pytest.mark.parametrize("reader", ["load_sweep", "read_results"])
def test_binary_garbage_is_not_text(tmp_path, reader):
    folder = _sweep_folder(tmp_path)
    path = folder / "results.csv"
    path.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(RunFolderError, match=r"results.csv: not text \(not UTF-8"):
        _readers(folder)[reader]()


@pytest.mark.parametrize("content", [b"\xff\xfe\x00garbage", b"grid: [unclosed\n", b"- a list\n"])
def test_a_damaged_sweep_file_is_named_by_load_sweep(tmp_path, content):
    folder = _sweep_folder(tmp_path)
    (folder / "sweep.yaml").write_bytes(content)
    with pytest.raises(RunFolderError, match=r"sweep.yaml: "):
        limb_mpc.load_sweep(folder)


def test_plot_of_a_sweep_folder_with_a_cut_table_is_exit_2_naming_it(tmp_path, capsys):
    folder = _sweep_folder(tmp_path)
    path = folder / "results.csv"
    path.write_bytes(path.read_bytes()[:-12])
    assert main(["plot", str(folder)]) == 2
    assert capsys.readouterr().err.startswith(f"error: {path}: cut mid-row")
