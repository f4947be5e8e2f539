"""The bundle schema (``uncle_bench.results.bundle_schema``): limits and possible values, checked
by ``verify`` and the site build alike, every refusal one line naming the file and the field;
and a site build that skips a bad bundle instead of dying on it.

The hostile bundles are made as a submitter would make them (``tests/tampered.py``: configs
rehashed, content hash resealed), or written by hand where ``json.dumps`` cannot write them.
"""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import pytest
import tampered as t
from typer.testing import CliRunner

from uncle_bench.cli import app
from uncle_bench.results import bundle_schema
from uncle_bench.results.bundle import (
    BundleError,
    load_bundle,
    load_bundles,
    make_bundle,
    scan_bundles,
)
from uncle_bench.results.bundle_schema import SchemaError, check_json, check_text_nesting

runner = CliRunner()
MAS_RUN_ID = "95ad4619-5bb0-48b1-8582-59b8168ac900"


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


def _refusal(path: Path) -> str:
    with pytest.raises(BundleError) as err:
        load_bundle(path)
    message = str(err.value)
    assert "\n" not in message
    return message


def _cell(payload, stage, j, metric, run=0):
    return next(r for r in payload["runs"][run]["rows"]
                if (r["stage"], r["eval_index"], r["metric"]) == (stage, j, metric))


def _by_hand(tmp_path: Path, name: str, old: str, new: str) -> Path:
    """The MAS smoke bundle's text with ``old`` (once) replaced by ``new``: what ``json.dumps``
    cannot write (the content hash is left as it was: these are refused before it is read)."""
    text = t.MAS_SMOKE.read_text(encoding="utf-8")
    assert text.count(old) == 1
    path = tmp_path / name
    path.write_text(text.replace(old, new), encoding="utf-8")
    return path


# --------------------------------------------------------------------------------------------
# Nesting and size
# --------------------------------------------------------------------------------------------


def test_an_800_deep_config_is_refused_naming_the_file_and_the_field(tmp_path):
    bad = t.tampered(tmp_path / "deep.json", t.nested_config(800))
    message = _refusal(bad)
    assert message.startswith(f"bundle {bad}: rejected: runs[0].config.strategy.params.deep[0]")
    assert message.endswith(f"nested deeper than {bundle_schema.MAX_DEPTH} levels")
    out = invoke("verify-bundle", bad)
    assert out.exit_code == 2 and f"bundle {bad}: rejected: runs[0].config" in out.stderr


def test_a_100000_deep_list_is_refused_without_recursion(tmp_path):
    deep = "[" * 100_000 + "0" + "]" * 100_000
    bad = _by_hand(tmp_path, "deeper.json", '"params": {}', '"params": {"deep": ' + deep + "}")
    message = _refusal(bad)
    assert message.startswith(f"bundle {bad}: rejected: runs[0].config.strategy.params.deep[0]")
    assert "nested deeper than 32 levels" in message
    # the checkers themselves: on the text, and on a value built without recursion
    with pytest.raises(SchemaError, match=r"^\[0\]\[0\].*nested deeper than 32 levels$"):
        check_text_nesting(deep)
    value: list = []
    for _ in range(100_000):
        value = [value]
    with pytest.raises(SchemaError, match=r"nested deeper than 32 levels"):
        check_json(value)
    # a bracket inside a string is no nesting
    check_text_nesting(json.dumps({"a": "[" * 100}))


def test_an_oversized_bundle_is_refused_from_its_size_before_it_is_read(tmp_path, monkeypatch):
    size = t.BUILTIN_SMOKE.stat().st_size  # six smoke runs
    assert 10 * size < bundle_schema.MAX_BUNDLE_BYTES < 200 * 2**20
    monkeypatch.setattr(bundle_schema, "MAX_BUNDLE_BYTES", size - 1)

    def no_read(self, *args, **kwargs):
        raise AssertionError(f"{self} was opened")

    monkeypatch.setattr(Path, "open", no_read)
    message = _refusal(t.BUILTIN_SMOKE)
    assert message == (f"bundle {t.BUILTIN_SMOKE}: rejected: the file is {size} bytes, "
                       f"more than the limit of {size - 1} bytes "
                       f"({(size - 1) / 2**20:g} MiB)")


# --------------------------------------------------------------------------------------------
# Values
# --------------------------------------------------------------------------------------------


def test_created_at_yesterday_is_refused_by_verify_and_named_by_build(tmp_path):
    bad = t.tampered(tmp_path / "bundles" / "yesterday.json",
                     t.set_run_field("created_at", "yesterday"))
    expected = (f"bundle {bad}: rejected: runs[0].created_at: must be an ISO 8601 time with a "
                'timezone (e.g. 2026-01-31T12:00:00+00:00) (got "yesterday")')
    assert _refusal(bad) == expected
    out = invoke("verify-bundle", bad)
    assert out.exit_code == 2 and f"error: {expected}" in out.stderr
    # a time without a timezone, or finished before it was created
    naive = t.tampered(tmp_path / "naive.json",
                       t.set_run_field("created_at", "2026-12-16T23:02:12"))
    assert "runs[0].created_at: must be an ISO 8601 time with a timezone" in _refusal(naive)
    early = t.tampered(tmp_path / "early.json",
                       t.set_run_field("finished_at", "2020-01-01T00:00:00+00:00"))
    assert ("runs[0].finished_at: 2020-01-01T00:00:00+00:00 is before created_at "
            "2026-12-16T23:02:12.310623+00:00") in _refusal(early)


def test_a_number_that_overflows_to_inf_is_refused_naming_the_file_and_the_field(tmp_path):
    bad = _by_hand(tmp_path, "inf.json", '"value": 66.445955052555', '"value": 1e400')
    message = _refusal(bad)
    assert message.startswith(f"bundle {bad}: rejected: runs[0].rows[0].value: inf is not "
                              "valid bundle JSON (numbers must be finite")


def _negative_mae(payload):
    _cell(payload, 2, 1, "mae")["value"] = -1.0


def _seed(payload):
    for run in payload["runs"]:
        run["seed"] = -5
    payload["requested"]["seeds"] = [0]


def _rmse_below_mae(payload):
    _cell(payload, 1, 2, "rmse")["value"] = _cell(payload, 1, 2, "mae")["value"] * 0.5


def _irmse_without_imae(payload):
    _cell(payload, 3, 3, "imae")["value"] = 0.0


_VALUE = r"runs\[0\]\.rows\[\d+\]\.value"
_FLOAT = r"[0-9.e+-]+"


@pytest.mark.parametrize("edit, expected", [
    (_negative_mae, _VALUE + r": must be >= 0 \(got -1\.0\)$"),
    (t.first_row("num_images", -7), r"runs\[0\]\.rows\[0\]\.num_images: must be >= 1 \(got -7\)$"),
    (_seed, r"runs\[0\]\.seed: must be >= 0 \(got -5\)$"),
    (t.set_rows(None, 0.0), r"runs\[0\]\.rows: every error value is 0: no depth-completion "
     r"model predicts every pixel of every evaluation image exactly$"),
    (_rmse_below_mae, _VALUE + f": rmse {_FLOAT} of a_2\\^1 is below its mae {_FLOAT} "
     r"\(a root mean square is never below the mean absolute value\)$"),
    (_irmse_without_imae, _VALUE + f": irmse {_FLOAT} of a_3\\^3 with a imae of 0"),
    (t.set_rows("rmse", 1.7e308), _VALUE + r": must be <= 1e\+48 \(got 1\.7e\+308\)"),
    (t.first_row("num_images", True), r"runs\[0\]\.rows\[0\]\.num_images: expected an "
     r"integer \(got true\)$"),
    (t.first_row("value", "12.5"), r'runs\[0\]\.rows\[0\]\.value: expected a number '
     r'\(got "12\.5"\)$'),
    (t.set_run_field("run_id", "../../index"), r'runs\[0\]\.run_id: must be a run id \(a '
     r'lowercase UUID\) \(got "\.\./\.\./index"\)$'),
    (t.set_run_field("device", "x" * 5000), r"runs\[0\]\.device: longer than 4096 characters "
     r"\(got 5000\)$"),
    (t.set_run_field("num_threads", 2**70), r"runs\[0\]\.num_threads: an integer beyond the "
     r"64-bit range$"),
    (t.set_run_field("extra", 1), r"runs\[0\]\.extra: unknown key$"),
], ids=["negative-mae", "num-images-7", "seed-5", "all-zero", "rmse-below-mae",
        "irmse-without-imae", "beyond-max-value", "bool-for-int", "str-for-number", "run-id",
        "long-string", "int-beyond-64-bits", "unknown-key"])
def test_an_impossible_value_is_refused_naming_the_file_and_the_field(tmp_path, edit, expected):
    bad = t.tampered(tmp_path / "bad.json", edit)
    message = _refusal(bad)
    prefix = f"bundle {bad}: rejected: "
    assert message.startswith(prefix) and re.match(expected, message[len(prefix):]), message


def test_odd_text_and_duplicate_keys_are_refused_naming_the_field(tmp_path):
    surrogate = _by_hand(tmp_path, "surrogate.json", '"device": "cpu (x86_64, 2 threads)"',
                         '"device": "cpu \\ud800"')
    assert _refusal(surrogate) == (f"bundle {surrogate}: rejected: runs[0].device: not valid "
                                   "Unicode text (a lone surrogate)")
    twice = _by_hand(tmp_path, "twice.json", '"params": {}', '"params": {"a": 1, "a": 2}')
    assert _refusal(twice) == (f"bundle {twice}: rejected: runs[0].config.strategy.params: key "
                               "'a' appears twice in one object")


# --------------------------------------------------------------------------------------------
# make_bundle and scan_bundles
# --------------------------------------------------------------------------------------------


def _parts(payload):
    return dict(plugin=payload["plugin"], requested=payload["requested"], runs=payload["runs"],
                harness_version=payload["harness_version"],
                protocol_version=payload["protocol_version"])


def test_make_bundle_validates_with_the_same_schema():
    payload = t.load(t.BUILTIN_SMOKE)
    assert make_bundle(**_parts(payload)).content_hash == payload["content_hash"]
    bad = copy.deepcopy(payload)
    bad["runs"][4]["rows"][7]["value"] = -0.5
    with pytest.raises(BundleError, match=r"^bundle not made: runs\[4\]\.rows\[7\]\.value: must "
                       r"be >= 0 \(got -0\.5\)$"):
        make_bundle(**_parts(bad))
    bad["runs"][4]["rows"][7]["value"] = float("nan")
    with pytest.raises(BundleError, match=r"^bundle not made: runs\[4\]\.rows\[7\]\.value: nan "
                       "is not valid bundle JSON"):
        make_bundle(**_parts(bad))


def test_scan_bundles_collects_the_rejections_and_keeps_the_rest(tmp_path):
    good = tmp_path / "a-good.json"
    good.write_bytes(t.MAS_SMOKE.read_bytes())
    seeds = t.tampered(tmp_path / "b-seeds.json", t.copy_as_seeds((0, 1)))
    bad = t.tampered(tmp_path / "c-negative.json", t.set_rows("mae", -1.0))
    again = tmp_path / "d-again.json"
    again.write_bytes(t.MAS_SMOKE.read_bytes())
    (tmp_path / "e-not-json.json").write_text("{")
    pairs, rejected = scan_bundles(tmp_path)
    runs = [run for _, run in pairs]
    assert [run["bundle_file"] for run in runs] == [str(good), str(seeds), str(seeds)]
    assert [run["seed"] for run in runs] == [0, 0, 1]
    assert runs[0]["bundle_hash"] == t.load()["content_hash"]
    assert [path.name for path, _ in rejected] == ["c-negative.json", "d-again.json",
                                                  "e-not-json.json"]
    reasons = [reason for _, reason in rejected]
    assert reasons[0].startswith("rejected: runs[0].rows[2].value: must be >= 0 (got -1.0)")
    assert reasons[1] == f"run {MAS_RUN_ID} is also in {good}"
    assert reasons[2].startswith("not valid bundle JSON (")
    with pytest.raises(BundleError) as err:
        load_bundles(tmp_path)
    assert str(err.value) == f"bundle {bad}: {reasons[0]}"


def test_scan_bundles_names_a_bundle_whose_check_fails_unexpectedly_and_goes_on(tmp_path,
                                                                               monkeypatch):
    (tmp_path / "a.json").write_bytes(t.MAS_SMOKE.read_bytes())
    (tmp_path / "b.json").write_bytes(t.BUILTIN_SMOKE.read_bytes())
    real = bundle_schema.check_bundle

    def fails_on_one_plugin(payload):
        if payload["plugin"]["distribution"] == "uncle-bench-mas":
            raise RuntimeError("a checker bug\non two lines")
        return real(payload)

    monkeypatch.setattr(bundle_schema, "check_bundle", fails_on_one_plugin)
    pairs, rejected = scan_bundles(tmp_path)
    assert len(pairs) == 6
    assert rejected == [(tmp_path / "a.json",
                         "could not be checked (RuntimeError: a checker bug on two lines)")]


# --------------------------------------------------------------------------------------------
# The site build
# --------------------------------------------------------------------------------------------


ODD = "\u202e<script>alert(1)</script>\u0301\U0001f600\ufeff"


def _extreme(payload):
    """The largest values, longest strings, deepest config and oddest text the schema allows."""
    run = payload["runs"][0]
    deep: object = "leaf"
    for _ in range(bundle_schema.MAX_DEPTH - 6):  # bundle > runs > [0] > config > strategy
        deep = [deep]
    run["config"]["strategy"]["params"] = {"deep": deep, ODD: "y" * 4096, "k" * 4096: ODD}
    run["device"] = (ODD * 20)[:200]
    run["num_threads"] = 2**63 - 1
    run["wall_time_s"] = 1e48
    for i, loss in enumerate(run["losses"]):
        loss["value"] = (1e48, -1e48, 0.0, 5e-324)[i % 4]
    for row in run["rows"]:
        row["value"] = 1e48 if row["metric"] in ("rmse", "irmse") else 5e-324


def test_leaderboard_build_skips_bad_bundles_names_them_and_exits_2(tmp_path):
    folder = tmp_path / "bundles"
    good = t.tampered(folder / "a-extreme.json", _extreme)
    deep = t.tampered(folder / "b-deep.json", t.nested_config(800))
    late = t.tampered(folder / "c-yesterday.json", t.set_run_field("created_at", "yesterday"),
                      base=t.BUILTIN_SMOKE)
    huge = t.tampered(folder / "d-huge.json", t.set_rows("rmse", 1.7e308), base=t.BUILTIN_SMOKE)
    deeper = folder / "e-deeper.json"
    deeper.write_text(t.MAS_SMOKE.read_text().replace(
        '"params": {}', '"params": {"deep": ' + "[" * 100_000 + "]" * 100_000 + "}"))
    out = invoke("leaderboard", "build", "--bundles", folder, "--out", tmp_path / "site")
    assert out.exit_code == 2, out.stdout + out.stderr
    skipped = [line for line in out.stderr.splitlines() if line.startswith("skipped bundle ")]
    assert len(skipped) == 4
    assert skipped[0].startswith(f"skipped bundle {deep}: rejected: runs[0].config.strategy.")
    assert skipped[1].startswith(f"skipped bundle {late}: rejected: runs[0].created_at: must be")
    assert skipped[2].startswith(f"skipped bundle {huge}: rejected: runs[0].rows[")
    assert "must be <= 1e+48 (got 1.7e+308)" in skipped[2]
    assert skipped[3].startswith(f"skipped bundle {deeper}: rejected: runs[0].config.strategy.")
    assert "error: 4 bundle(s) skipped" in out.stderr
    site = tmp_path / "site"
    assert (site / "index.html").is_file()
    assert "wrote" in out.stdout and "(1 runs)" in out.stdout
    page = (site / "runs" / f"{MAS_RUN_ID}.html").read_text(encoding="utf-8")
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in page and "<script>alert" not in page
    assert f"bundle {good.name}" in page
    # the Python API keeps refusing by default, naming the first bad bundle
    from uncle_bench.reporting.site import LeaderboardError, build_leaderboard

    with pytest.raises(LeaderboardError, match="b-deep.json: rejected: runs"):
        build_leaderboard(tmp_path / "strict", bundles=folder)


def test_leaderboard_build_skips_a_bundle_whose_labels_are_not_its_configs(tmp_path):
    """The site shows a bundle's labels only after check_bundle (as verify-bundle does): one run
    copied as seeds 0, 1, 2 is skipped with the field named, the good bundle is built."""
    folder = tmp_path / "bundles"
    t.tampered(folder / "a-good.json", lambda payload: None)
    copied = t.tampered(folder / "b-seeds.json", t.copy_as_seeds())
    out = invoke("leaderboard", "build", "--bundles", folder, "--out", tmp_path / "site")
    assert out.exit_code == 2, out.stdout + out.stderr
    skipped = [line for line in out.stderr.splitlines() if line.startswith("skipped bundle ")]
    assert len(skipped) == 1 and skipped[0].startswith(f"skipped bundle {copied}: rejected: ")
    assert "field seed: 1, but its config says 0" in skipped[0]
    assert "(1 runs)" in out.stdout
    assert (tmp_path / "site" / "runs" / f"{MAS_RUN_ID}.html").is_file()


def test_submit_rebuilds_the_site_past_another_bad_bundle_in_its_folder(tmp_path):
    from uncle_bench.cli.submit_cmd import _build_site
    from uncle_bench.core.loader import get_registry

    folder = tmp_path / "submissions"
    t.tampered(folder / "a-good.json", lambda payload: None)
    bad = t.tampered(folder / "b-bad.json", t.set_run_field("created_at", "yesterday"))
    lines: list[str] = []
    index = _build_site(tmp_path / "site", folder, get_registry(), lines.append)
    assert index is not None and index.is_file()
    assert [line for line in lines if line.startswith("skipped ")] == [
        line for line in lines if line.startswith(f"skipped bundle {bad}: rejected: runs[0].created_at")]
    assert any(line.startswith("skipped ") for line in lines)
