"""facebooth eval identify and bench identify on tiny synthetic populations."""

import csv
import json

import numpy as np

from facebooth.cli._main import main


def test_eval_identify_synthetic_writes_plots_and_report(tmp_path, capsys):
    out = tmp_path / "eval"
    args = [
        "eval",
        "identify",
        "--synthetic",
        "3",
        "--sessions",
        "2",
        "--strangers",
        "1",
        "--train-people",
        "4",
        "--model",
        "train",
    ]
    assert main([*args, "--bootstrap", "20", "--workers", "2", "--out", str(out), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result["matchers"]) == {"euclidean", "cosine", "within_scatter"}
    for key in ("rank1", "rank5", "eer", "fnmr_at_fmr", "fnir_at_fpir", "fta"):
        assert key in result
    assert 0.0 <= result["rank1"] <= 1.0 and 0.0 <= result["fta"] <= 1.0
    for name in ("cmc.png", "det.png", "scores.csv", "report.md", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    report = (out / "report.md").read_text()
    assert "seed" in report.lower() and "synthetic booth" in report
    rows = list(csv.reader((out / "scores.csv").open()))
    assert len(rows) > 1


def test_eval_identify_refuses_overlapping_training_subjects(tmp_path, capsys):
    for name, subjects in (("test.csv", ["a", "b"]), ("train.csv", ["b", "c"])):
        with (tmp_path / name).open("w") as f:
            f.write("subject,session,path\n" + "".join(f"{s},0,{s}0\n" for s in subjects))
    code = main(
        [
            "eval",
            "identify",
            "--manifest",
            str(tmp_path / "test.csv"),
            "--train-manifest",
            str(tmp_path / "train.csv"),
            "--calibration",
            str(tmp_path / "nowhere"),
            "--model",
            "train",
        ]
    )
    assert code == 1
    assert "must be disjoint" in capsys.readouterr().err


def test_bench_identify_small(capsys):
    args = [
        "bench",
        "identify",
        "--subjects",
        "3",
        "--strangers",
        "1",
        "--train-people",
        "4",
        "--sessions",
        "2",
    ]
    assert main([*args, "--workers", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["subjects"] == 3 and result["backend"] == "sqlite"
    assert result["probes"] == result["mated_probes"] + result["nonmated_probes"]
    assert result["nonmated_probes"] == 1 - sum(
        f["subject"].startswith("x") for f in result["failed_captures"]
    )
    assert set(result["time_s"]) >= {"reconstruct_per_walker", "identify_per_probe"}
    assert "0.01" in result["fnir_at_fpir"]


def test_training_keeps_the_people_accepted_twice():
    from facebooth.bench._population import ProcessedCapture, trainable

    def cap(subject, session, ok):
        return ProcessedCapture(
            subject, session, object() if ok else None, None if ok else "x", 0.1
        )

    results = [
        cap("a", "0", True), cap("a", "1", True), cap("a", "2", False),
        cap("b", "0", True), cap("b", "1", False),
        cap("c", "0", False), cap("c", "1", False),
        cap("d", "0", True), cap("d", "1", True),
    ]  # fmt: skip
    kept, dropped = trainable(results)
    assert dropped == ["b", "c"]
    assert [(r.subject, r.session) for r in kept] == [
        ("a", "0"),
        ("a", "1"),
        ("d", "0"),
        ("d", "1"),
    ]


def test_a_face_the_descriptor_cannot_describe_is_a_failed_capture():
    from facebooth.bench._population import ProcessedCapture, describable

    class Descriptor:
        min_valid = 0.5

        def support_coverage(self, faces):
            return np.array([f["cover"] for f in faces])

    results = [
        ProcessedCapture("a", "0", {"cover": 0.9}, None, 0.1),
        ProcessedCapture("a", "1", {"cover": 0.47}, None, 0.1),
        ProcessedCapture("b", "0", None, "mask: too dark", 0.1),
    ]
    out = describable(results, Descriptor())
    assert out[0] is results[0] and out[2] is results[2]
    assert out[1].aligned is None and out[1].subject == "a" and out[1].session == "1"
    assert out[1].reason == (
        "descriptor: the face covers 47% of the descriptor's support (at least 50% needed)"
    )


def test_bench_identify_with_the_shipped_model_reports_its_operating_point(capsys):
    from facebooth.booth._shipped import load_shipped_models

    args = ["bench", "identify", "--subjects", "3", "--strangers", "2", "--sessions", "2"]
    assert main([*args, "--model", "shipped", "--workers", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    shipped = load_shipped_models()
    op = result["operating_point"]
    assert result["train_people"] == 0 and result["threshold_supported"]
    assert op["threshold"] == shipped.threshold and op["fmr_nominal"] == shipped.target_fmr
    assert op["n_mated_searches"] + op["n_nonmated_searches"] == result["probes"]
    # rates are counts over searches: FPIR a multiple of one over the non-mated searches
    assert op["smallest_measurable_fpir"] == 1.0 / op["n_nonmated_searches"]
    assert np.isclose(
        op["fpir"] * op["n_nonmated_searches"], round(op["fpir"] * op["n_nonmated_searches"])
    )
    assert 0.0 <= op["fnir"] <= 1.0
