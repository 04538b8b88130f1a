"""The demo: a polychromatic loop through the MKID detector with photon noise; OG tracking recovers
r0 and compensation raises the Strehl; the report's numbers and figures are those of the outputs."""

import datetime as dt
import io
import json
import re
from html.parser import HTMLParser

import numpy as np
import pytest
import xarray as xr
from matplotlib import image as mpimg
from PIL import Image
from scipy.stats import norm

from polypwfs import __version__, plots
from polypwfs.config import load_preset
from polypwfs.simulation.demo import OUTPUT_FILES, TELEMETRY_FILES, run_demo
from polypwfs.spectral.bands import resolve_bands
from polypwfs.spectral.photometry import photon_rate
from polypwfs.wfs.mkid import DETECTOR_PRESETS

DURATION = 0.6  # s: 300 frames at 500 Hz (the preset runs 1 s); 0.2 s settling, 2 tracker windows


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    cfg = load_preset("demo").updated(**{"run.duration": f"{DURATION} s"})
    report = run_demo(cfg, out)
    return out, report, json.loads((out / "summary.json").read_text()), cfg


class _Page(HTMLParser):
    """Tables (as lists of rows of cell texts), links and images of the report."""

    def __init__(self):
        super().__init__()
        self.tables, self.links, self.images, self._cell = [], [], [], None

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = ""
        elif tag == "a":
            self.links.append(attrs["href"])
        elif tag == "img":
            self.images.append(attrs["src"])

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self.tables[-1][-1].append(self._cell.strip())
            self._cell = None


def _page(report):
    page = _Page()
    page.feed(report.read_text(encoding="utf-8"))
    return page


def test_demo_runs_through_the_mkid_with_photon_noise(demo):
    """The stated star (G2V, H = 10.2) through the MEC array: the detected photons per frame are
    counts whose mean is photometry x QE x the Gaussian energy scatter of the MKID (docs/mkid.md
    Eq. 2, computed here independently) x the exposure."""
    out, _, _, cfg = demo
    assert cfg.detector.kind == "mkid" and cfg.source.magnitude == 10.2
    tel = xr.load_dataset(out / TELEMETRY_FILES["OG compensation"], engine="h5netcdf")
    photons = tel["photons"].values  # (time, band)
    np.testing.assert_array_equal(photons, np.round(photons))  # counts, not normalised intensities
    bands = resolve_bands(cfg.pyramid.bands)
    area = np.pi / 4 * cfg.telescope.diameter**2  # the circular pupil, no obstruction
    rate = photon_rate("G2V", 10.2, "H", bands, collecting_area_m2=area, throughput=cfg.source.throughput)
    mec = DETECTOR_PRESETS["mec"]
    # R = R0 (lambda0 / lambda) with alpha = 1: FWHM_E = h c / (R0 lambda0) at every energy
    hc = 1.98644586e-25  # [J m]
    sigma = hc / (mec.energy_resolution * mec.resolution_wavelength) / (2 * np.sqrt(2 * np.log(2)))
    energy = hc / np.array([b.centre_m for b in bands])  # photons at the band centres (1 per band)
    lo, hi = hc / np.array([b.end_m for b in bands]), hc / np.array([b.start_m for b in bands])
    measured = norm.cdf((hi[:, None] - energy) / sigma) - norm.cdf((lo[:, None] - energy) / sigma)  # (band, lambda)
    predicted = mec.quantum_efficiency * measured @ rate / cfg.control.frame_rate  # photons per frame per band
    # in-band fractions 0.74, 0.61, 0.65, 0.68 (docs/mkid.md). The diffraction-limited frames
    # (calibration) hold 0.99-1.01 of this prediction; in closed loop the field stop (+-20 lambda/D
    # at Z, +-10.7 at H) also cuts the residual halo beyond the DM's control radius: measured
    # 0.88-0.90 of it in every band. A QE, leakage or photometry error of >= 10% leaves [0.8, 1].
    ratio = photons.mean(axis=0) / predicted
    assert np.all((ratio > 0.8) & (ratio < 1.0)), ratio
    # photon noise: the frame-to-frame variance is at least the Poisson variance (= the mean) of
    # each band (closed-loop flux changes only add to it). The sample variance of n Gaussian-like
    # draws scatters by sqrt(2 / (n - 1)) relative: allow 4 of those (0.33 at n = 300); a
    # noise-free or normalised frame (variance << mean) still fails by orders of magnitude.
    n = photons.shape[0]
    fano = photons.var(axis=0, ddof=1) / photons.mean(axis=0)
    assert np.all(fano >= 1 - 4 * np.sqrt(2 / (n - 1))), fano


def test_tracking_and_compensation(demo):
    _, _, summary, _ = demo
    plain, comp = summary["no compensation"], summary["OG compensation"]
    # r0 = 8 cm with photon noise at H = 10.2 through the MKID: the tracker's r0 within 20% (paper
    # H7: stable at 8 cm; measured 9.3 cm on this 0.6 s run with the band-response-weighted LUT,
    # 7.85 cm before it; the MKID's band leakage is in the LUT's band averages)
    assert comp["r0_tracked_m"] == pytest.approx(0.08, rel=0.2)
    assert plain["r0_tracked_m"] == pytest.approx(0.08, rel=0.2)
    # compensating the optical gains raises the K-band Strehl (paper H8; 1 s preset: 0.736 -> 0.757)
    assert comp["strehl_k"] > plain["strehl_k"] + 0.005


def test_report_says_what_was_simulated(demo):
    out, report, _, cfg = demo
    text = re.sub(r"<[^>]+>", " ", report.read_text(encoding="utf-8"))
    today = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d")
    for fragment in (
        f"polypwfs {__version__}", today,
        "4 m telescope", "Z (882 nm), Y (1030 nm), J (1250 nm), H (1644 nm)", "MKID, preset mec",
        "G2V, H = 10.2", "with photon noise", "r0 = 8 cm at 500 nm", "500 Hz",
    ):
        assert fragment in text, fragment
    config = {row[0]: row[1] for row in _page(report).tables[0]}
    assert config["seed"] == str(cfg.seed) == "7"
    assert config["source"].startswith("G2V, H = 10.2")


def test_report_summary_table_is_summary_json(demo):
    _, report, summary, _ = demo
    table = next(t for t in _page(report).tables if t[0][0] == "run")
    header = table[0]
    assert "residual rms [nm]" in header and "r0 tracked [cm]" in header
    for row in table[1:]:
        values = dict(zip(header, row))
        s = summary[values["run"]]
        assert float(values["Strehl, long-exposure PSF"]) == pytest.approx(s["strehl_k"], rel=1e-3)
        assert float(values["residual rms [nm]"]) == pytest.approx(s["residual_rms_nm"], rel=1e-3)
        assert float(values["r0 tracked [cm]"]) == pytest.approx(s["r0_tracked_m"] * 100, rel=1e-3)
        assert int(values["frames"]) == s["frames"] == round(DURATION * 500)


def test_every_output_is_linked_and_documented(demo):
    out, report, _, _ = demo
    page = _page(report)
    for name in TELEMETRY_FILES.values():
        assert name in page.links and (out / name).is_file()
    assert all((out / link).is_file() for link in page.links)
    assert {"strehl.png", "residual_rms.png", "psf.png", "psd.png", "frames.png", "og_ratios.png", "r0_track.png"} == set(page.images)
    written = {p.name for p in out.iterdir() if p.is_file() and p.suffix != ".png"}
    assert written == {k for k in OUTPUT_FILES if "*" not in k and "/" not in k}
    assert [p.name for p in (out / "cache").iterdir()][0].startswith("og-lut-")


def _png(path_or_fig):
    if hasattr(path_or_fig, "savefig"):
        buf = io.BytesIO()
        path_or_fig.savefig(buf, dpi=110, format="png")
        buf.seek(0)
        return mpimg.imread(buf)
    return mpimg.imread(path_or_fig)


def test_figures_show_the_telemetry_files(demo):
    """strehl.png and residual_rms.png are exactly the telemetry files plotted: re-rendered from
    the NetCDF files they are pixel-identical, and a changed telemetry gives another image."""
    out, _, _, cfg = demo
    tel = {label: xr.load_dataset(out / name, engine="h5netcdf") for label, name in TELEMETRY_FILES.items()}
    lam = cfg.run.metric_wavelength * 1e6
    np.testing.assert_array_equal(_png(out / "strehl.png"), _png(plots.plot_strehl(tel, lam)))
    np.testing.assert_array_equal(_png(out / "residual_rms.png"), _png(plots.plot_residual_rms(tel)))
    changed = {k: v.copy(deep=True) for k, v in tel.items()}
    changed["OG compensation"]["strehl_k"][100:] *= 0.8
    assert not np.array_equal(_png(out / "strehl.png"), _png(plots.plot_strehl(changed, lam)))
    # each PNG names the run and file it shows
    meta = Image.open(out / "strehl.png").info
    assert TELEMETRY_FILES["OG compensation"] in meta["Source"] and "OG compensation" in meta["Description"]
    assert TELEMETRY_FILES["OG compensation"] in Image.open(out / "frames.png").info["Source"]


def test_frame_figure_is_in_photon_counts(demo):
    """The frames' panels: colour bar and axis labels, totals in photons equal to the telemetry's
    last frame (the figure is re-made from the same numbers the title quotes)."""
    out, _, _, _ = demo
    tel = xr.load_dataset(out / TELEMETRY_FILES["OG compensation"], engine="h5netcdf")
    last = tel["photons"].values[-1]
    frames = np.zeros((4, 8, 8))
    frames[:, 0, 0] = last
    fig = plots.plot_frames(frames, ["Z", "Y", "J", "H"], "photons")
    panels = [ax for ax in fig.axes if ax.get_title()]
    assert [ax.get_title() for ax in panels] == [f"{b}: {n:.4g} photons" for b, n in zip("ZYJH", last)]
    assert all(ax.get_xlabel() == "detector pixel x" for ax in panels)
    assert sum(ax.get_ylabel() == "photons per pixel" for ax in fig.axes) == 4  # one colour bar each
