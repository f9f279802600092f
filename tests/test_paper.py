"""The paper's claims, asserted from the metrics `fpev-can paper` writes."""

import json

import pytest

from fpev_can.cli import main


@pytest.fixture(scope="module")
def paper_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    assert main(["-q", "paper", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def metrics(paper_out):
    return json.loads((paper_out / "metrics.json").read_text())


def test_files_written(paper_out):
    for name in ("fig2", "fig4", "fig9", "fig10", "fig11"):
        png = paper_out / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_metrics_schema(metrics):
    f2 = metrics["fig2"]
    assert f2["sample_time_s"] == 0.001 and f2["tire_radius_m"] == 0.287
    assert set(f2["counts_per_sample"]) == {"8", "12", "16", "20"}
    assert all(len(v) == len(f2["speed_mps"]) for v in f2["counts_per_sample"].values())
    for b in ("12", "16", "20"):
        assert {"omega_err_max", "omega_dot_err_max"} <= set(metrics["fig4"][b])
    for b in ("12", "20"):
        assert {"lambda_err_rms_adhesion", "lambda_err_max_adhesion", "lambda_err_rms_slip"} <= set(
            metrics["fig9"][b]
        )
        assert {"lambda_target", "lambda_peak", "lambda_mean_settled", "lambda_pp_settled"} <= set(
            metrics["fig10_11"][b]
        )
    assert metrics["config"]["base"]["vehicle"]["mass_kg"] == 1300


def test_fig2_20bit_over_100_counts_at_start(metrics):
    f2 = metrics["fig2"]
    i = f2["speed_mps"].index(0.5)
    assert f2["counts_per_sample"]["20"][i] > 100  # "more than 100 pulses even in start"
    assert f2["counts_per_sample"]["12"][i] <= 2  # "only a few pulses"


def test_fig4_quantization_noise(metrics):
    f4 = metrics["fig4"]
    assert f4["12"]["omega_dot_err_max"] > 10.0  # "over 10 rad/s^2, unacceptable"
    assert f4["20"]["omega_dot_err_max"] < 0.2  # "under 0.2 rad/s^2"
    assert (
        f4["12"]["omega_dot_err_max"]
        > f4["16"]["omega_dot_err_max"]
        > f4["20"]["omega_dot_err_max"]
    )


def test_fig9_adhesion_error(metrics):
    f9 = metrics["fig9"]
    assert f9["20"]["lambda_err_rms_adhesion"] * 4 < f9["12"]["lambda_err_rms_adhesion"]
    assert f9["20"]["lambda_err_max_adhesion"] * 4 < f9["12"]["lambda_err_max_adhesion"]


def test_fig10_11_twenty_bit_tracks_better(metrics):
    f = metrics["fig10_11"]
    assert f["20"]["lambda_target"] == 0.2
    assert f["12"]["lambda_peak"] > 0.9 and f["20"]["lambda_peak"] > 0.9  # the 0.05 s spin
    err12 = abs(f["12"]["lambda_mean_settled"] - 0.2)
    err20 = abs(f["20"]["lambda_mean_settled"] - 0.2)
    assert err20 < err12
    assert f["20"]["lambda_pp_settled"] < f["12"]["lambda_pp_settled"]
    assert f["20"]["lambda_err_max_settled"] < f["12"]["lambda_err_max_settled"]


def test_fig10_study_reports_variants(metrics):
    rows = {r["variant"]: r for r in metrics["fig10_study"]}
    assert "base" in rows and len(rows) >= 6
    # the four-corner car is four quarter cars: same slip trajectory
    assert rows["four corners (whole car)"]["lambda_mean_settled"] == pytest.approx(
        rows["base"]["lambda_mean_settled"], abs=1e-6
    )
    # the speed-form SRE removes most of eq. 10's estimation error (see README)
    assert (
        rows["speed form + Fdr 20 Hz"]["lambda_est_err_rms_settled"]
        < 0.5 * rows["base"]["lambda_est_err_rms_settled"]
    )
