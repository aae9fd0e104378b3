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
        assert not any(k.startswith(("result.", "check.")) for k in props)  # not as text
        assert mdf.header.author == "ada" and mdf.header.department == "bench-X"
        files = hdf5_files(folder)
        assert len(mdf.groups) == len(files) + 1 == 3  # the acquisitions and "results"
        assert "simulated time" in props["time_base"]  # the twin: one simulated time base
        assert "simulated time" in header.findtext("TX")
        end = -np.inf
        for i, path in enumerate(files):
            group = mdf.groups[i].channel_group
            assert group.acq_name == path.stem
            # a short comment; the waveform's JSON in a named attachment
            comment = ET.fromstring(group.comment)
            assert "waveform in attachment" in comment.findtext("TX")
            assert len(group.comment) < 2000
            cg = {e.get("name"): e for e in comment.iter("e")}
            assert cg["procedure"].text == "step" and cg["sample_rate_hz"].get("type") == "integer"
            data, file_name, _ = mdf.extract_attachment(i)
            assert file_name.name == cg["waveform_attachment"].text == f"{path.stem}.waveform.json"
            with h5py.File(path) as h5:
                assert json.loads(bytes(data)) == json.loads(h5.attrs["waveform"])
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
        # the results: one typed channel each, U, limits, decision and rule in its comment
        assert mdf.groups[-1].channel_group.acq_name == "results"
        s = mdf.get("result.step.t90_ms_a100")
        assert s.samples.dtype == np.float64 and 0 < s.samples[0] < 50 and s.unit == "ms"
        res = json.loads((folder / "results.json").read_text())
        check = next(
            c for step in res["procedures"] for c in step["checks"] if c["name"] == "t90_ms_a100"
        )
        assert s.samples[0] == check["value"]
        fields = {e.get("name"): e for e in ET.fromstring(s.comment).iter("e")}
        assert fields["U"].get("type") == "float" and fields["U"].get("unit") == "ms"
        assert float(fields["U"].text) == pytest.approx(check["uncertainty"])
        assert fields["max"].get("type") == "float" and float(fields["max"].text) == 50.0
        assert fields["decision"].text == "pass" and fields["rule"].text == "simple"
        assert "min" not in fields  # a bound not set is left out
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
    # results typed: the value a float with unit, U, limits, decision and rule beside it
    key = "result.step.t90_ms_a100"
    assert isinstance(tdms.properties[key], float) and 0 < tdms.properties[key] < 50
    assert tdms.properties[f"{key}.unit"] == "ms"
    assert isinstance(tdms.properties[f"{key}.U"], float) and tdms.properties[f"{key}.U"] > 0
    assert tdms.properties[f"{key}.max"] == 50.0 and f"{key}.min" not in tdms.properties
    assert tdms.properties[f"{key}.decision"] == "pass"
    assert tdms.properties[f"{key}.rule"] == "simple"
    files = hdf5_files(folder)
    assert [g.name for g in tdms.groups()] == [p.stem for p in files]
    assert "simulated time" in tdms.properties["time_base"]
    end = -np.inf
    for group, path in zip(tdms.groups(), files, strict=True):
        assert group.properties["procedure"] == "step"
        assert "waveform in property waveform_json" in group.properties["description"]
        assert "waveform" not in group.properties
        with h5py.File(path) as h5:
            assert json.loads(group.properties["waveform_json"]) == json.loads(h5.attrs["waveform"])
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


def test_a_rig_run_is_on_the_wall_clock(record, tmp_path):
    """A run on a real rig: each acquisition where it started (s since the run's start),
    said in the file."""
    import shutil

    _, folder = record
    rig = tmp_path / "runs" / f"{folder.name}-rig"
    shutil.copytree(folder, rig)
    meta = json.loads((rig / "run.json").read_text())
    meta["run_id"], meta["device"] = rig.name, {**meta.get("device", {}), "kind": "can"}
    (rig / "run.json").write_text(json.dumps(meta))
    target = tmp_path / "rig.mf4"
    r = bench("export", rig.name, "--out", rig.parent, "--format", "mdf4", "-o", target)
    assert r.returncode == 0, r.stderr
    mdf = asammdf.MDF(target)
    try:
        props = {e.get("name"): e.text for e in ET.fromstring(mdf.header.comment).iter("e")}
        assert props["time_base"].startswith("wall clock")
        for i, path in enumerate(hdf5_files(rig)):
            s = mdf.get(f"s01a{i + 1:02d}.flow")
            with h5py.File(path) as h5:
                offset = float(h5.attrs["start_time"]) - meta["started"]
                np.testing.assert_allclose(s.timestamps, h5["t"][()] + offset, atol=1e-9)
    finally:
        mdf.close()
