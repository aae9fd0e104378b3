"""What a QA department receives: the certificate and report (checked in a real headless
browser), the PDF, CSV and xlsx exports read back, trends across runs of one serial,
history filters, figures in JUnit XML, self-describing HDF5 read without project code."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from datetime import datetime
from pathlib import Path

import pytest
from conftest import BROWSER, DRIVER, ROOT, bench

from bench.report import QUIET_BROWSER_FLAGS

# one worker builds this module's shared runs once (pyproject: --dist loadgroup)
pytestmark = pytest.mark.xdist_group("qa")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Three runs of serial SN-4711 (before, during, after a repair: the null bias moves)
    and one of SN-9, on the twin, as a shop's index holds them."""
    out = tmp_path_factory.mktemp("runs")
    ids = []
    for serial, bias in (("SN-4711", "0.9"), ("SN-4711", "0.4"), ("SN-4711", "0.1"), ("SN-9", "0")):
        r = bench(
            "run",
            "recipes/flow.yaml",
            "--json",
            "--out",
            str(out),
            "--serial",
            serial,
            "--operator",
            "ada",
            "--twin-set",
            f"null_bias_pct={bias}",
        )
        assert r.returncode == 0, r.stderr[-2000:]
        ids.append(json.loads(r.stdout)["run_id"])
    return out, ids


def text(page) -> str:
    """A PDF page's text with ligatures (ﬁ) as letters."""
    import unicodedata

    return unicodedata.normalize("NFKC", page.extract_text())


def report_of(runs) -> tuple[Path, str]:
    out, ids = runs
    d = out / ids[0]
    return d, (d / "report.html").read_text()


def test_the_report_opens_with_a_certificate_and_shows_checks_readably(runs):
    _, page = report_of(runs)
    cert = page[page.index("id='certificate'") : page.index("</section>")]
    for words in (
        "Valve test certificate",
        "SN-4711",
        "ada",
        "example-servo-40",
        "digital twin",
        "Recipe SHA-256",
        "ValveBench",
        "PASSED",
        "Tested by",
        "Authorised by",
        "The results relate only to the item tested",
        "Certificate number",
        "Date of issue",
    ):
        assert words in cert, words
    assert "DIGITAL TWIN RUN" in page  # the label every printed page carries
    checks = page[page.index("<table class='checks'>") :]
    assert "Rated flow, positive signal" in checks and "l/min" in checks
    # the definition with its source
    assert "Hysteresis" in checks and "Source: Moog servovalve terminology" in checks
    assert "0.9" in checks  # the first run's null bias, at the characteristic's resolution
    assert "-0.001397" not in page


@pytest.mark.browser
def test_the_report_in_a_real_browser(runs):
    """Headless Chromium: the page renders without console errors, and printed on A4 the
    certificate is the first page, whole."""
    import base64

    import pypdf
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.print_page_options import PrintOptions

    d, _ = report_of(runs)
    opts = webdriver.ChromeOptions()
    opts.binary_location = BROWSER
    for flag in ("--headless=new", *QUIET_BROWSER_FLAGS):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(DRIVER), options=opts)
    try:
        driver.get((d / "report.html").resolve().as_uri())
        assert driver.title.startswith("Valve test report")
        assert driver.find_element(By.ID, "certificate").is_displayed()
        assert len(driver.find_elements(By.CSS_SELECTOR, "svg")) >= 1
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        assert errors == []
        po = PrintOptions()
        po.page_width, po.page_height = 21.0, 29.7  # A4, cm
        pdf = base64.b64decode(driver.print_page(po))
    finally:
        driver.quit()
    path = d / "browser.pdf"
    path.write_bytes(pdf)
    pages = [text(p) for p in pypdf.PdfReader(path).pages]
    # the certificate opens with the results on page one, every page numbered
    assert "Valve test certificate" in pages[0] and "Results" in pages[0]
    assert f"page 1 of {len(pages)}" in pages[0]
    assert any("Authorised by" in p for p in pages)


@pytest.mark.browser
def test_report_pdf(runs, tmp_path):
    import pypdf

    out, ids = runs
    r = bench("report", ids[1], "--out", str(out), "--pdf", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    pages = [text(p) for p in pypdf.PdfReader(doc["pdf"]).pages]
    assert len(pages) >= 2
    assert "Valve test certificate" in pages[0] and "Results" in pages[0]
    assert all("DIGITAL TWIN RUN" in p for p in pages)  # on every page
    assert all(f"of {len(pages)}" in p for p in pages)  # page x of y
    printed = " ".join(" ".join(pages).split())  # a narrow column breaks its lines
    # what the screen folds is printed open: every definition and every budget
    assert "Source: Moog servovalve terminology" in printed and "contribution" in printed
    assert "Transducers and their calibrations" in printed


def test_pdf_without_a_browser_says_what_is_missing(runs, monkeypatch):
    from bench import report

    out, ids = runs
    monkeypatch.setattr(report, "find_browser", lambda: None)
    with pytest.raises(RuntimeError, match="needs Chromium"):
        report.write_pdf(out / ids[0])


def test_csv_export_of_several_runs_reads_back(runs, tmp_path):
    out, ids = runs
    r = bench("export", *ids[:3], "--out", str(out), "-o", str(tmp_path / "x"))
    assert r.returncode == 0, r.stderr
    with open(tmp_path / "x" / "checks.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 * 8  # eight checks in recipes/flow.yaml, three runs, one table
    assert {r["run_id"] for r in rows} == set(ids[:3])
    bias = [r for r in rows if r["characteristic"] == "null_bias_pct"]
    assert [round(float(r["measured"]), 1) for r in bias] == [0.9, 0.4, 0.1]
    assert bias[0]["unit"] == "%" and bias[0]["lower"] == "-1.0" and bias[0]["passed"] == "True"
    assert bias[0]["bench"]  # the bench it ran on (the host name here)
    assert datetime.strptime(bias[0]["date"], "%Y-%m-%d %H:%M:%S")
    curve = tmp_path / "x" / "curves" / ids[0] / "01-flow-001.csv"
    with open(curve, newline="") as f:
        header = next(csv.reader(f))
    assert header[0] == "t [s]" and "flow [l/min]" in header


def test_xlsx_export_reads_back_with_openpyxl(runs, tmp_path):
    from openpyxl import load_workbook

    out, ids = runs
    target = tmp_path / "qa.xlsx"
    r = bench("export", *ids, "--out", str(out), "--format", "xlsx", "-o", str(target))
    assert r.returncode == 0, r.stderr
    wb = load_workbook(target)
    assert wb.sheetnames == ["checks", "flow", "samples"]  # one sheet per procedure
    for ws in wb.worksheets:  # every sheet: the header frozen, an autofilter over it all
        assert ws.freeze_panes == "A2" and ws.auto_filter.ref == ws.dimensions
    checks = list(wb["checks"].iter_rows(values_only=True))
    assert checks[0][:4] == ("run_id", "bench", "date", "serial") and len(checks) == 1 + 4 * 8
    date = wb["checks"]["C2"]
    assert isinstance(date.value, datetime) and date.is_date  # a date, not text
    assert date.number_format == "yyyy-mm-dd hh:mm:ss"
    assert checks[1][1]  # the bench
    flow = list(wb["flow"].iter_rows(values_only=True))
    assert flow[0][:5] == ("run_id", "bench", "acquisition", "sample", "t [s]")
    # every run's acquisition, thinned evenly to ≤ 2000 rows (every 23rd of 45001 samples:
    # the approach to +A, one whole cycle and the return to 0), and the workbook says so
    assert len(flow) == 1 + 4 * 1957
    assert flow[1][2:5] == ("01-flow-001", 0, 0.0)
    assert flow[2][3] == 23 and flow[2][4] == pytest.approx(0.023)
    samples = list(wb["samples"].iter_rows(values_only=True))
    assert samples[0] == (
        "run_id",
        "bench",
        "acquisition",
        "sheet",
        "samples",
        "rows",
        "stride",
        "rows are",
    )
    assert samples[1] == (
        ids[0],
        checks[1][1],
        "01-flow-001",
        "flow",
        45001,
        1957,
        23,
        "every 23rd sample of 45001",
    )
    assert len(samples) == 1 + 4
    # every sample when asked
    full = tmp_path / "full.xlsx"
    r = bench(
        "export", ids[0], "--out", str(out), "--format", "xlsx", "-o", str(full), "--all-samples"
    )
    assert r.returncode == 0, r.stderr
    wb = load_workbook(full, read_only=True)
    assert wb["flow"].max_row == 1 + 45001
    assert list(wb["samples"].iter_rows(values_only=True))[1][5:] == (
        45001,
        1,
        "every sample",
    )


def test_a_trend_across_runs_of_one_serial(runs):
    out, ids = runs
    r = bench("trend", "null_bias_pct", "--serial", "SN-4711", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    values = json.loads(r.stdout)["values"]
    assert [v["run_id"] for v in values] == ids[:3]  # oldest first, SN-9 left out
    assert [round(v["value"], 1) for v in values] == [0.9, 0.4, 0.1]  # the repair shows
    assert all(v["unit"] == "%" and v["passed"] for v in values)
    r = bench("trend", "null_bias_pct", "--valve", "example-servo-40", "--out", str(out))
    assert r.returncode == 0 and "SN-9" in r.stdout  # the fleet
    svg = out / "trend.svg"
    r = bench("trend", "null_bias_pct", "--serial", "SN-4711", "--out", str(out), "--plot", svg)
    text = svg.read_text()
    assert r.returncode == 0 and "<svg" in text[:1000]
    assert "lower limit" in text and "upper limit" in text  # the limits drawn with the values
    assert "days since" not in text  # time as dates
    # a name that is not a characteristic: exit 2, naming the recorded ones
    r = bench("trend", "null_bias", "--out", str(out), "--json")
    reason = json.loads(r.stdout)["reason"]
    assert r.returncode == 2 and "did you mean 'null_bias_pct'?" in reason
    # a known one with no values under the filter: an empty table
    r = bench("trend", "null_bias_pct", "--serial", "SN-0", "--out", str(out), "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["values"] == []


def test_history_filters(runs):
    out, ids = runs

    def listed(*args: str) -> list[str]:
        r = bench("history", "--out", str(out), "--json", *args)
        assert r.returncode == 0, r.stderr
        return [x["id"] for x in json.loads(r.stdout)["runs"]]

    assert listed("--serial", "SN-9") == [ids[3]]
    assert set(listed("--serial", "SN-4711", "--status", "passed")) == set(ids[:3])
    assert listed("--valve", "nope") == []
    assert listed("--since", "2000-01-01") and listed("--until", "2000-01-01") == []
    r = bench("history", "--out", str(out), "--since", "yesterday", "--json")
    assert r.returncode == 2 and "YYYY-MM-DD" in json.loads(r.stdout)["reason"]


def test_figures_in_junit_xml(tmp_path):
    xml = tmp_path / "junit.xml"
    r = subprocess.run(
        [
            *(sys.executable, "-m", "pytest", str(ROOT / "recipes" / "flow.yaml")),
            *("-p", "no:cacheprovider", f"--junitxml={xml}", "--bench-out", str(tmp_path)),
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-2000:]
    props = {p.get("name"): p.get("value") for p in ET.parse(xml).getroot().iter("property")}
    hyst = json.loads(props["flow.hysteresis_pct"])
    assert hyst["max"] == 1.0 and hyst["unit"] == "%" and hyst["passed"] is True
    assert 0 < hyst["value"] < 1.0
    assert "record_dir" in props


def test_hdf5_records_open_in_xarray_without_project_code(runs, tmp_path):
    out, ids = runs
    (h5,) = (out / ids[0] / "data").glob("*.h5")
    code = (
        "import sys, json, xarray as xr\n"
        "ds = xr.open_dataset(sys.argv[1], engine='h5netcdf')\n"
        "print(json.dumps({'dims': dict(ds.sizes), 'units': {k: ds[k].attrs.get('units') "
        "for k in ds.variables}, 'attrs': {k: str(v) for k, v in ds.attrs.items()}}))\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code, str(h5)], capture_output=True, text=True, cwd=tmp_path
    )
    if "No module named" in r.stderr:
        pytest.skip(f"xarray/h5netcdf not installed: {r.stderr.strip().splitlines()[-1]}")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["dims"] == {"t": 45001}  # time is the dimension (a scale) of every channel
    assert doc["units"]["t"] == "s" and doc["units"]["flow"] == "l/min"
    assert doc["units"]["p_a"] == "bar"
    attrs = doc["attrs"]
    assert attrs["run_id"] == ids[0] and attrs["serial"] == "SN-4711"
    assert attrs["valve"] == "example-servo-40" and attrs["procedure"] == "flow"
    assert attrs["sample_rate_hz"] == "1000" and len(attrs["recipe_sha256"]) == 64
