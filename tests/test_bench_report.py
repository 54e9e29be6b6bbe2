"""bench/report.py: the table, target ratios and plot from throughput.json files."""

import json

import pytest

from bench import report


def _doc(tmp_path, results, name="throughput.json"):
    doc = dict(
        date_utc="2026-12-15T03:00:00+00:00",
        gpu=dict(name="NVIDIA H100 80GB HBM3"),
        breakdown=dict(step_s=0.2, sgd_s=0.15, rollout_and_gae_s=0.05),
        argv_train_envs=4096,
        results=results,
    )
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return str(path)


def _ok(kind, n, steps_per_s, compile_s=10.0, name=None):
    return dict(
        kind=kind,
        name=name or f"{kind}-{n}",
        num_envs=n,
        status="ok",
        steps_per_s=steps_per_s,
        compile_s=compile_s,
        memory=dict(peak_bytes_in_use=2**30),
    )


def test_ratios_come_from_the_same_file_and_size(tmp_path):
    path = _doc(
        tmp_path,
        [
            _ok("limit", 4096, 1_000_000.0),
            _ok("ppo", 4096, 500_000.0, 40.0),
            _ok("rcpo", 4096, 600_000.0, 20.0),
            _ok("rcpo", 1024, 300_000.0),
            _ok("ppo", 16384, 900_000.0),
            _ok("rcpo", 4096, 1e9, name="rcpo-4096-triton"),  # a variant: never a ratio's numerator
        ],
    )
    rows = report.ratios(report.load(path))
    assert [r["num_envs"] for r in rows] == [1024, 4096]
    assert rows[0]["vs_ppo"] is None and rows[0]["vs_limit"] is None
    assert rows[1]["vs_ppo"] == pytest.approx(1.2) and rows[1]["vs_limit"] == pytest.approx(0.6)
    assert (rows[1]["rcpo_compile_s"], rows[1]["ppo_compile_s"]) == (20.0, 40.0)


def test_markdown_marks_the_4096_targets_and_lists_what_did_not_run(tmp_path):
    path = _doc(
        tmp_path,
        [
            _ok("limit", 4096, 1_000_000.0),
            _ok("ppo", 4096, 500_000.0),
            _ok("rcpo", 4096, 600_000.0),
            dict(kind="rcpo", name="rcpo-16384", num_envs=16384, status="skipped", note="budget: not started"),
        ],
    )
    text = report.markdown([report.load(path)])
    assert "| NVIDIA H100 80GB HBM3 | 4096 | 1.20x (target >= 1.1x: met) | 0.60x (target >= 0.8x: missed) |" in text
    assert "| limit (raw env, random actions) | 4096 | 1,000,000 | 10.0 | 1.00 GiB |" in text
    assert "rcpo-16384: skipped budget: not started" in text
    assert "train_step split at 4096 envs: step 200.0 ms, sgd 150.0 ms, rollout and gae 50.0 ms" in text


def test_plot_writes_a_png(tmp_path):
    path = _doc(tmp_path, [_ok("limit", 1024, 4e5), _ok("limit", 4096, 1.4e6), _ok("rcpo", 4096, 1.2e6)])
    png = tmp_path / "plot.png"
    assert report.main([path, "--png", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_file_without_results_is_refused(tmp_path):
    bad = tmp_path / "x.json"
    bad.write_text("{}")
    with pytest.raises(ValueError, match="no 'results' list"):
        report.load(str(bad))
