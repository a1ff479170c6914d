"""``bench experiment``: every packaged experiment parses and runs end to end in its quick
form (one module-scoped run of all seven, sharing one training cache), a rerun trains
nothing, bad files are refused naming the file and key, and the cache key follows the
training config."""
from __future__ import annotations

import csv
import math

import pytest

from bench.experiment import runner
from bench.experiment.spec import experiment_names, load_experiment
from dgtr.errors import UsageError

NAMES = ["abtta", "data-scale", "dsmt", "lambda-pen", "multipass", "queries", "sota"]


def test_every_packaged_experiment_parses():
    assert experiment_names() == NAMES
    for name in NAMES:
        exp = load_experiment(name)
        quick = exp.resolved(quick=True)
        assert exp.description and exp.columns and exp.row_keys() == quick.row_keys()
        assert all(r.folder is None for r in quick.runs)  # the quick form never writes to results/
        for t in quick.trainings.values():
            _recipe, cfg = runner.training_config(t)  # every training config builds
            steps = sum(s.steps for s in _recipe.stages(cfg))
            assert steps <= 8, (name, t.name, steps)  # quick trainings are a few steps
        for run in quick.runs:
            assert run.max_objects == 1 and run.grasps_per_object == 2


def test_no_experiment_chooses_on_the_test_split():
    """Every run that selects objects from a split names a training split's dataset, so
    ``--dataset`` cannot move it (the loader refuses the rest: the bad-file cases below);
    and every packaged experiment's choosing runs are such runs."""
    for name in NAMES:
        exp = load_experiment(name)
        moved = exp.resolved(quick=False, dataset="mini:train")
        for run, run2 in zip(exp.runs, moved.runs):
            if run.split_of or (run.objects or "").startswith("@"):
                assert run.dataset and not run.dataset.endswith(":test") and run2.dataset == run.dataset
            if run.name in ("val", "select"):
                assert run.split_of or (run.objects and "val" in run.objects), (name, run.name)


def test_sota_is_the_reference_run():
    """The sota run's --methods are scripts/reference.sh's: the same bench run identity."""
    from dgtr.learning.registry import parse_method_specs

    exp = load_experiment("sota")
    (run,) = exp.runs
    ours = runner._methods(run, {})
    ref = parse_method_specs("gt,dgtr,dgtr_star=dgtr,ddg,grasptta,unidexgrasp,scenediffuser", ["dgtr_star.top_k=4"])
    assert ours == ref
    assert (run.dataset or exp.dataset) == "mini:test" and run.bootstrap == 1000 and run.seeds == (0,)
    assert run.timing_objects == 10 and run.folder == "results/reference/mini_test"


def _write(tmp_path, text: str):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return path


GOOD = """description = "x"
columns = ["success_any"]
[runs.test.rows.a]
method = "gt"
"""


@pytest.mark.parametrize("text, message", [
    (GOOD + "colour = 1\n", "unknown key(s) ['colour']"),
    (GOOD.replace('method = "gt"', 'method = "dgtrr"'), "method 'dgtrr': not a registered method. Did you mean dgtr"),
    ('description = "x"\ncolumns = ["success_any"]\n', "missing runs"),
    (GOOD.replace("success_any", "sucess_any"), "columns: ['sucess_any']"),
    (GOOD + 'training = "nope"\n', "training 'nope': no such training"),
    (GOOD + '[trainings.t]\nmethod = "gt"\n', "[trainings.t]: method: method 'gt' has no training recipe"),
    (GOOD + '[[expect]]\nmetric = "success_any"\nbetter = "test/a"\nworse = "test/b"\n', "'test/b' is not a row"),
    (GOOD + '[quick]\nmax_objets = 1\n', "[quick]: unknown key(s) ['max_objets']"),
    # nothing is chosen on, or trained on, a test split
    (GOOD + '[runs.pick]\nobjects = "@dgtr/model/weights/dgtr_mini/split.json:val"\n[runs.pick.rows.b]\n'
     'method = "gt"\n', "must name its dataset"),
    (GOOD + '[runs.pick]\ndataset = "mini:test"\nobjects = "@dgtr/model/weights/dgtr_mini/split.json:val"\n'
     '[runs.pick.rows.b]\nmethod = "gt"\n', "a selection run may not be on a test split"),
    (GOOD + '[trainings.t]\nmethod = "dgtr"\nset = [\'train.dataset="mini:test"\']\n[runs.v]\n'
     'dataset = "mini:train"\nsplit_of = "t"\n[runs.v.rows.c]\nmethod = "gt"\n', "a test split"),
])
def test_a_bad_file_is_refused_naming_the_file_and_key(tmp_path, text, message):
    (tmp_path / "good.toml").write_text(GOOD)
    assert load_experiment(tmp_path / "good.toml").row_keys() == ["test/a"]  # the file they all break
    path = _write(tmp_path, text)
    with pytest.raises(UsageError) as e:
        load_experiment(path)
    assert message in str(e.value) and str(path) in str(e.value)


@pytest.mark.parametrize("options, message", [
    ('{ tta_moderate_translation = "false" }', "tta_moderate_translation: expected a bool"),
    ("{ tta_stepz = 5 }", "unknown option(s) ['tta_stepz']"),
    ("{ top_k = 2.5 }", "top_k: expected an int"),
    ("{ guidance = 1 }", "unknown option(s) ['guidance']"),
])
def test_a_bad_row_option_is_refused_before_anything_trains(tmp_path, monkeypatch, options, message):
    """Row options were once checked only when the row was built, after its trainings."""
    text = ('description = "x"\ncolumns = ["success_any"]\n[trainings.t]\nmethod = "dgtr"\n'
            'config = "dgtr/model/configs/mini_cpu.toml"\n'
            f'[runs.test.rows.a]\nmethod = "dgtr"\ntraining = "t"\noptions = {options}\n')
    exp = load_experiment(_write(tmp_path, text))

    def no_training(*a, **k):
        raise AssertionError("trained before the rows were checked")

    monkeypatch.setattr(runner, "Trainer", no_training)
    with pytest.raises(UsageError) as e:
        runner.run_experiment(exp, out=tmp_path / "out", cache=tmp_path / "cache", workers=1, log=lambda _: None)
    assert message in str(e.value) and "run test, row a" in str(e.value)


def test_an_unknown_name_lists_the_experiments(capsys):
    from bench.cli import main

    assert main(["experiment", "dsmtt"]) == 2
    err = capsys.readouterr().err
    assert "Did you mean dsmt" in err and "sota" in err and "Traceback" not in err
    assert main(["experiment", "list"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in NAMES) and "Table 1" in out


def test_the_config_hash_follows_the_training_config():
    exp = load_experiment("dsmt").resolved(quick=True)
    t = exp.trainings["dsmt"]
    h = runner.config_hash(t.method, runner.training_config(t)[1])
    again = runner.config_hash(t.method, runner.training_config(t)[1])
    changed = runner.config_hash(t.method, runner.training_config(t)[1].override(["train.lr=0.001"]))
    assert h == again and h != changed
    other = {n: runner.config_hash(x.method, runner.training_config(x)[1]) for n, x in exp.trainings.items()}
    assert len(set(other.values())) == 3  # the ablations are three trainings
    # queries' N = 4 is the quick dsmt training (both the quick tiny size): one cache folder
    q4 = load_experiment("queries").resolved(quick=True).trainings["n4"]
    assert runner.config_hash(q4.method, runner.training_config(q4)[1]) == h


def test_data_scale_varies_only_the_training_set_size():
    """data-scale's three trainings are one recipe at three sizes with one validation split:
    the all-object one is dsmt's training (one cache folder), the other two differ from it
    in ``train.max_objects`` alone."""
    exp = load_experiment("data-scale").resolved(quick=False)
    cfgs = {n: runner.training_config(t)[1] for n, t in exp.trainings.items()}
    dsmt = load_experiment("dsmt").resolved(quick=False).trainings["dsmt"]
    assert runner.config_hash("dgtr", cfgs["full"]) == runner.config_hash(dsmt.method, runner.training_config(dsmt)[1])
    assert [cfgs[n].train.max_objects for n in ("full50", "full150", "full")] == [50, 150, 0]
    for n in ("full50", "full150"):
        same = cfgs[n].override(["train.max_objects=0"])
        assert runner.config_hash("dgtr", same) == runner.config_hash("dgtr", cfgs["full"]), n  # same split and seed too


def test_an_option_added_at_its_neutral_default_keeps_the_cached_trainings_keys():
    """The cache keys the committed tables name (results/experiments/*/table.md) stay
    valid when a config field is added whose default changes nothing
    (``runner.HASH_NEUTRAL``); the field at another value is another training."""
    keys = {("dsmt", "dsmt"): "e9d2d18435c30c2e", ("dsmt", "no_static"): "122b60f2dbac011b",
            ("lambda-pen", "pen0"): "f170bbac0cea0d44", ("lambda-pen", "ramp"): "90c6bd2a28f36666"}
    for (name, training), key in keys.items():
        t = load_experiment(name).resolved(quick=False).trainings[training]
        cfg = runner.training_config(t)[1]
        assert runner.config_hash(t.method, cfg) == key, (
            f"{name}/{training}: its cache key moved; a config field added at a default that changes "
            "nothing belongs in bench.experiment.runner.HASH_NEUTRAL")
        assert runner.config_hash(t.method, cfg.override(['model.translation="anchor"'])) != key


def test_the_dsmt_ablation_options_reach_the_recipe():
    from dgtr.model.config import TrainConfig
    from dgtr.model.dsmt import DSMT

    cfg = TrainConfig.default()
    assert [s.options["matching"] for s in DSMT().stages(cfg)] == ["dynamic", "static", "static"]
    off = cfg.override(["train.static_matching=false"])
    assert [s.options["matching"] for s in DSMT().stages(off)] == ["dynamic"] * 3
    ramp = cfg.override(["train.dmt_steps=0", "train.smw_steps=0", "train.pen_ramp_steps=4"])
    assert [DSMT.pen_ramp(ramp, s) for s in (0, 1, 3, 10, None)] == [0.25, 0.5, 1.0, 1.0, 1.0]
    assert DSMT.pen_ramp(cfg, 2000) == 1.0


@pytest.fixture(scope="module")
def quick_tables(tmp_path_factory):
    """Every experiment's quick form, run once into a temporary folder; one training cache."""
    root = tmp_path_factory.mktemp("experiments")
    cache = root / "cache"
    out = {}
    for name in NAMES:
        exp = load_experiment(name).resolved(quick=True)
        runner.run_experiment(exp, out=root / name, cache=cache, workers=1, quick=True, log=lambda line: None,
                              command=f"bench experiment {name} --quick")
        out[name] = (exp, root / name)
    return out, cache


@pytest.mark.parametrize("name", NAMES)
def test_each_quick_form_writes_its_table(quick_tables, name):
    tables, _cache = quick_tables
    exp, out = tables[name]
    with (out / "table.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [f"{r['run']}/{r['row']}" for r in rows] == exp.row_keys()
    for r in rows:
        for c in exp.columns:
            assert r[c] != "" and math.isfinite(float(r[c])), (name, r["row"], c)
        assert r["command"] == f"bench experiment {name} --quick" and r["commit"] and float(r["wall_s"]) > 0
        assert int(float(r.get("n_grasps") or 2)) >= 1
    md = (out / "table.md").read_text()
    assert exp.description in md and "Quick form" in md and all(f"| {r['row']} |" in md for r in rows)
    assert md.count("paper: ") == len(exp.expect)


def test_a_trained_row_scores_its_own_checkpoint(quick_tables):
    """dsmt's three stage rows score three different checkpoints of one training."""
    import json

    tables, _cache = quick_tables
    _exp, out = tables["dsmt"]
    manifest = json.loads((out / "runs" / "test" / "manifest.json").read_text())
    digests = {m["label"]: m.get("checkpoint_sha256") or json.dumps(m, sort_keys=True) for m in manifest["methods"]}
    assert len({digests["dmt"], digests["dmt_smw"], digests["dmt_smw_smpt"]}) == 3


def test_a_rerun_trains_nothing(quick_tables, monkeypatch):
    tables, cache = quick_tables
    exp, out = tables["dsmt"]
    before = {p: p.stat().st_mtime_ns for p in cache.glob("*/model/weights.pt")}
    assert len(before) >= 3

    def no_training(*a, **k):
        raise AssertionError("the trainer ran on a rerun")

    monkeypatch.setattr(runner, "Trainer", no_training)
    notes = []
    runner.run_experiment(exp, out=out, cache=cache, workers=1, quick=True, log=notes.append,
                          command="bench experiment dsmt --quick")
    assert sum("reusing" in n for n in notes) == 3
    assert sum("already complete" in n for n in notes) == 2  # the runs too: nothing simulated again
    assert {p: p.stat().st_mtime_ns for p in cache.glob("*/model/weights.pt")} == before


def test_a_full_form_run_folder_elsewhere_still_gets_its_table(quick_tables, tmp_path):
    """A run with its own folder (sota's full form writes into results/reference/mini_test)
    leaves the table's folder unmade until the leaderboard is written: it must be made."""
    import dataclasses

    tables, cache = quick_tables
    exp, out = tables["sota"]
    (run,) = exp.runs
    moved = dataclasses.replace(exp, runs=(dataclasses.replace(run, folder=str(out / "runs" / run.name)),))
    table_dir = tmp_path / "not" / "made"
    notes = []
    runner.run_experiment(moved, out=table_dir, cache=cache, workers=1, quick=True, use_folders=True,
                          log=notes.append, command="bench experiment sota --quick")
    assert any("already complete" in n for n in notes)  # the run was found finished where its folder says
    assert (table_dir / f"leaderboard_{run.name}.csv").is_file() and (table_dir / "table.md").is_file()
