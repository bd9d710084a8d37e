"""The inspection report (`fortezza report`): on the processed quick site against its
ground truth and its store, on the viewer's small test site for the PDF and the bad
inputs."""

from __future__ import annotations

import html.parser
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

from fortezza.cli import main
from fortezza.errors import UserError
from fortezza.io import read_json
from fortezza.site import SiteFolder
from overlays.monitoring.pipeline import run as monitor
from overlays.monitoring.store import open_store
from publish.pdf import find_chromium, pdf_page_count
from publish.report import write_report
from tests.viewer.site_builder import build_site

SECRET_ENV = {"FORTEZZA_TEST_SMTP_PASSWORD": "pw-7f3a9c-never-shown",
              "FORTEZZA_TEST_HOOK_TOKEN": "tok-51d2e8-never-shown"}  # fmt: skip
NOTIFY_TOML = """
[[notify.email]]
host = "127.0.0.1"
port = 9
starttls = false
sender = "fortezza@example.org"
to = ["eng@example.org"]
username_env = "FORTEZZA_TEST_SMTP_USER"
password_env = "FORTEZZA_TEST_SMTP_PASSWORD"

[[notify.webhook]]
url = "http://127.0.0.1:9/hook?key=query-secret-9b1"
token_env = "FORTEZZA_TEST_HOOK_TOKEN"
"""


class _Page(html.parser.HTMLParser):
    """Rows (their data-* attributes) of each table by id, and every external reference."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: dict[str, list[dict[str, str]]] = {}
        self.external: list[str] = []
        self.images: list[str] = []
        self._table: str | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        if tag == "table":
            self._table = a.get("id")
            self.rows.setdefault(self._table or "", [])
        elif tag == "tr" and self._table and any(k.startswith("data-") for k in a):
            self.rows[self._table].append({k[5:]: v for k, v in a.items() if k.startswith("data-")})
        if tag == "img":
            self.images.append(a.get("src", ""))
        for key in ("src", "href"):
            if key in a and not a[key].startswith(("data:", "#")):
                self.external.append(f"{tag} {key}={a[key]}")
        if tag == "link":
            self.external.append(f"link {a}")

    def handle_endtag(self, tag: str) -> None:
        if tag == "table":
            self._table = None


def _parse(path: Path) -> tuple[str, _Page]:
    text = path.read_text(encoding="utf-8")
    p = _Page()
    p.feed(text)
    return text, p


@pytest.fixture(scope="module")
def quick_report(processed_site, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "report.html"
    return write_report(processed_site, out), out


def test_report_on_the_processed_quick_site(processed_site, quick_report):
    """The true pairs, the store's alerted pairs and its latest values, self-contained."""
    res, out = quick_report
    text, page = _parse(out)
    cfg = processed_site.load_config()
    assert cfg.site.name in text and cfg.site.description[:40] in text
    # every pair of the ground truth has its rows, and no other pair
    truth = read_json(processed_site.ground_truth_dir / "pairs.json")
    last_epoch = sorted(truth)[-1]
    true_pairs = {r["id"] for r in truth[last_epoch]}
    latest = page.rows["latest"]
    assert {r["subject"] for r in latest if r["kind"] == "pair"} == true_pairs
    # the open alerts are the store's, and include every pair that truly opened beyond
    # the alert limit by more than the markers' noise
    with open_store(processed_site, create=False) as st:
        now = st.alerts(current_only=True)
        alerted = {(a.kind, a.subject_id, a.quantity) for a in now}
        assert {(r["kind"], r["subject"], r["quantity"]) for r in page.rows["alerts"]} == alerted
        lim = cfg.thresholds.opening_alert_mm
        moved = {r["id"] for r in truth[last_epoch] if abs(r["opening_mm"]) > lim + 0.5}
        assert moved, "the quick site's anomaly opens the crack beyond the limit"
        assert moved <= {s for k, s, q in alerted if k == "pair" and q == "opening_mm"}
        # every latest value is the store's, to the last digit, with its σ and unit
        assert len(latest) == len(res.latest) > 6 * len(true_pairs)
        for r in latest:
            p = st.latest(r["kind"], r["subject"], r["quantity"])  # type: ignore[arg-type]
            assert p is not None and float(r["value"]) == p.value
            assert (r["sigma"] == "") == (p.sigma is None)
            if p.sigma is not None:
                assert float(r["sigma"]) == p.sigma
            assert r["unit"] == st.quantities(r["kind"], r["subject"])[r["quantity"]]  # type: ignore[arg-type]
        # a chart per judged series
        assert res.n_charts == len({(a.kind, a.subject_id, a.quantity) for a in st.current()})
    # the picture inlined, nothing to fetch
    assert res.picture is not None and {f"pair {p}" for p in true_pairs} <= set(res.picture.drawn)
    assert page.images and all(s.startswith("data:image/png;base64,") for s in page.images)
    assert page.external == []
    assert {r["epoch"] for r in page.rows["how-markers"]} == set(processed_site.epochs())


def test_report_as_of_an_earlier_epoch(processed_site, tmp_path):
    """--epoch E leaves out what came after E: before the anomaly no pair is in alert."""
    epochs = processed_site.epochs()
    res = write_report(processed_site, tmp_path / "r.html", epoch=epochs[-2])
    _, page = _parse(tmp_path / "r.html")
    assert not [a for a in res.open_alerts if a.kind == "pair"]
    assert all(v.time.date().isoformat() <= epochs[-2] for v in res.latest)
    assert {r["epoch"] for r in page.rows["how-markers"]} == set(epochs[:-1])
    with pytest.raises(UserError, match="not an epoch of the store"):
        write_report(processed_site, tmp_path / "r2.html", epoch="1999-01-01")


@pytest.fixture(scope="module")
def small_site(tmp_path_factory) -> Iterator[SiteFolder]:
    """The viewer's test wall, monitored, with notification targets whose secrets are set."""
    site = build_site(tmp_path_factory.mktemp("small") / "site")
    with open(site.config_path, "a", encoding="utf-8") as f:
        f.write(NOTIFY_TOML)
    with pytest.MonkeyPatch.context() as mp:
        for k, v in SECRET_ENV.items():
            mp.setenv(k, v)
        monitor(site, show_progress=False)
        yield site


def test_no_secret_in_the_report(small_site, tmp_path):
    res = write_report(small_site, tmp_path / "r.html")
    text = (tmp_path / "r.html").read_text(encoding="utf-8")
    assert res.open_alerts  # 11-12 opened 1.2 mm against the 1 mm limit
    for secret in [*SECRET_ENV.values(), "query-secret-9b1", "FORTEZZA_TEST_SMTP_PASSWORD"]:
        assert secret not in text


def test_bad_input_is_one_line(tmp_path, capsys):
    # no store at all
    site = build_site(tmp_path / "bare", monitoring=False)
    assert main(["report", str(site.root), "--out", str(tmp_path / "r.html")]) == 2
    err = capsys.readouterr().err
    assert "no monitoring store yet" in err and len(err.strip().splitlines()) == 1
    # a store without a single measurement
    monitor(site, show_progress=False)
    with pytest.raises(UserError, match="no measurements in the monitoring store"):
        write_report(site, tmp_path / "r.html")
    with pytest.raises(UserError, match=r"\.html or \.pdf"):
        write_report(site, tmp_path / "r.docx")
    assert not (tmp_path / "r.html").exists()


@pytest.mark.browser
def test_pdf_through_headless_chromium(small_site, tmp_path):
    try:
        find_chromium()
    except UserError as e:
        pytest.skip(str(e))
    out = tmp_path / "report.pdf"
    assert main(["report", str(small_site.root), "--out", str(out)]) == 0
    data = out.read_bytes()
    assert data.startswith(b"%PDF-") and data.rstrip().endswith(b"%%EOF")
    assert pdf_page_count(data) >= 2  # site and picture, tables, charts
    assert b"/Count " in data


def test_pdf_without_chromium_says_what_to_do(small_site, tmp_path, monkeypatch):
    monkeypatch.setenv("FORTEZZA_CHROMIUM", str(tmp_path / "no-such-chromium"))
    with pytest.raises(UserError, match="FORTEZZA_CHROMIUM"):
        write_report(small_site, tmp_path / "r.pdf")
    monkeypatch.delenv("FORTEZZA_CHROMIUM")
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.setattr(shutil, "which", lambda _name: None)
    with pytest.raises(UserError, match="headless Chromium"):
        write_report(small_site, tmp_path / "r.pdf")
    assert not (tmp_path / "r.pdf").exists()
