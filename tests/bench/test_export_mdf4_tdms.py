"""``bench export --format mdf4|tdms``: the curves of every acquisition with units,
channel comments and the run's metadata, read back with asammdf and npTDMS alone (no
project code reads them), sample for sample against the record's HDF5 files (h5py)."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest
from conftest import bench
from dbruns import run

asammdf = pytest.importorskip("asammdf")
nptdms = pytest.importorskip("nptdms")


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    r = run(out, None, "bench-X", "SN-42")
    return out, out / r.run_id


def hdf5_files(folder):
    return sorted((folder / "data").glob("*.h5"))


def test_mdf4_reads_back_with_asammdf(record, tmp_path):
    out, folder = record
    target = tmp_path / "run.mf4"
    r = bench("export", folder.name, "--out", out, "--format", "mdf4", "-o", target, "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["files"] == [str(target)]
    mdf = asammdf.MDF(target)
    try:
        assert mdf.version.startswith("4.")
        header = ET.fromstring(mdf.header.comment)
        props = {e.get("name"): e.text for e in header.iter("e")}
        assert props["run_id"] == folder.name and props["serial"] == "SN-42"
        assert props["bench"] == "bench-X" and props["operator"] == "ada"
        assert props["valve"] == "example-servo-40" and props["status"] == "passed"
        assert float(props["result.step.t90_ms_a100"]) > 0
        assert mdf.header.author == "ada" and mdf.header.department == "bench-X"
        files = hdf5_files(folder)
        assert len(mdf.groups) == len(files) == 2
        assert "simulated time" in props["time_base"]  # the twin: one simulated time base
        assert "simulated time" in header.findtext("TX")
        end = -np.inf
        for i, path in enumerate(files):
            group = mdf.groups[i].channel_group
            assert group.acq_name == path.stem
            assert json.loads(group.comment)["procedure"] == "step"
            prefix = f"s01a{i + 1:02d}"
            with h5py.File(path) as h5:
                t = h5["t"][()]
                for name in ("command", "spool", "flow", "p_a", "p_b"):
                    s = mdf.get(f"{prefix}.{name}")  # unique: no group needed
                    assert s.display_names == {name: "display"} and name in s.comment
                    if name in ("command", "spool"):  # the record's rel, in % as reported
                        assert s.unit == "%" and h5[name].attrs["units"] == "rel"
                        np.testing.assert_allclose(s.samples, h5[name][()] * 100, rtol=1e-12)
                    else:
                        assert s.unit == h5[name].attrs["units"]
                        np.testing.assert_array_equal(s.samples, h5[name][()])
                    # acquisitions laid end to end in the order run, one sample apart
                    np.testing.assert_allclose(np.diff(s.timestamps), np.diff(t), atol=1e-9)
                    assert s.timestamps[0] > end
                rate = float(h5.attrs["sample_rate_hz"])
                if i:
                    assert s.timestamps[0] == pytest.approx(end + 1 / rate)
                end = s.timestamps[-1]
    finally:
        mdf.close()


def test_tdms_reads_back_with_nptdms(record, tmp_path):
    out, folder = record
    r = bench("export", folder.name, "--out", out, "--format", "tdms", "-o", tmp_path, "--json")
    assert r.returncode == 0, r.stderr
    target = tmp_path / f"{folder.name}.tdms"
    assert json.loads(r.stdout)["files"] == [str(target)]
    tdms = nptdms.TdmsFile.read(target)
    assert tdms.properties["run_id"] == folder.name
    assert tdms.properties["serial"] == "SN-42" and tdms.properties["bench"] == "bench-X"
    assert tdms.properties["check.step.t90_ms_a100"] == "pass"
    files = hdf5_files(folder)
    assert [g.name for g in tdms.groups()] == [p.stem for p in files]
    assert "simulated time" in tdms.properties["time_base"]
    end = -np.inf
    for group, path in zip(tdms.groups(), files, strict=True):
        assert group.properties["procedure"] == "step"
        with h5py.File(path) as h5:
            rate = float(h5.attrs["sample_rate_hz"])
            assert group.properties["sample_rate_hz"] == rate
            t = group["t"][:]
            np.testing.assert_allclose(np.diff(t), np.diff(h5["t"][()]), atol=1e-9)
            assert t[0] > end  # one time base, no overlap
            end = t[-1]
            assert group["t"].properties["unit_string"] == "s"
            for name in ("command", "spool", "flow", "p_a", "p_b", "p_p"):
                ch = group[name]
                assert ch.properties["description"]
                assert ch.properties["wf_increment"] == pytest.approx(1 / rate)
                np.testing.assert_allclose(ch.time_track(), t, atol=1e-9)
                if name in ("command", "spool"):
                    assert ch.properties["unit_string"] == "%"
                    np.testing.assert_allclose(ch[:], h5[name][()] * 100, rtol=1e-12)
                else:
                    assert ch.properties["unit_string"] == h5[name].attrs["units"]
                    np.testing.assert_array_equal(ch[:], h5[name][()])


def test_several_runs_into_one_file_is_bad_usage(record, tmp_path):
    out, folder = record
    r = bench("export", folder.name, folder.name, "--out", out, "--format", "tdms", "-o", tmp_path)
    assert r.returncode == 0  # a folder takes several
    r = bench(
        "export",
        folder.name,
        folder.name,
        "--out",
        out,
        "--format",
        "mdf4",
        "-o",
        tmp_path / "x.mf4",
        "--json",
    )
    assert r.returncode == 2 and "folder" in json.loads(r.stdout)["reason"]
