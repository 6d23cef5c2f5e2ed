"""The sim-to-real evaluation on the pendulum: files, policies, pi_LM flat, f_real = f_sim."""

from __future__ import annotations

import csv
import gzip
import json
from dataclasses import asdict

import jax
import numpy as np
import pytest
import torch
from benchmark_scripts import run_benchmark

from learning import Prior
from learning.checkpoint import make_checkpoint, save_checkpoint
from learning.heldout import iterations_to_threshold
from sbnc.backends.rollout import open_loop_cost
from sbnc.tasks import get_task
from sbnc.tasks.crane import PUBLISHED_RANDOMIZATION, CraneRandomization
from sbnc_cli import main
from sim2real.evaluate import (
    HYBRID_STARTS,
    POLICIES,
    Sim2RealConfig,
    draw_f_real,
    draw_runs,
    evaluate,
    lower_cost_plans,
    summarise,
    write_outputs,
)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A small prior with non-zero weights (so pi_LM differs from the nominal plan)."""
    task = get_task("pendulum")
    prior = Prior.zero(task, hidden=(8,), seed=0)
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in prior.net.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=gen))
    path = tmp_path_factory.mktemp("ckpt") / "prior.pt"
    save_checkpoint(path, make_checkpoint(prior, iteration=1))
    return path


def tiny_config(checkpoint, **fields) -> Sim2RealConfig:
    """One model, two states, 3 iterations of N = 4 on the C engine, and ``fields``."""
    sizes = {"models": 1, "states": 2, "iterations": 3, "samples": 4, "backend": "c"}
    return Sim2RealConfig(checkpoint=str(checkpoint), **(sizes | fields))


def test_sim2real_quick_path_writes_every_file(checkpoint, tmp_path, capsys):
    out = tmp_path / "s2r"
    code = main(
        [
            "sim2real",
            "--checkpoint",
            str(checkpoint),
            "--models",
            "2",
            "--states",
            "2",
            "--iterations",
            "5",
            "--samples",
            "8",
            "--mpc-steps",
            "3",
            "--mpc-iterations",
            "2",
            "--mpc-hybrid-start",
            "prior",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    printed = capsys.readouterr()
    # One "wrote" line, at the end; the open loop's hand-over is progress on stderr.
    assert printed.out.count("wrote ") == 1 and "wrote " not in printed.err
    assert "open loop done, closed loop next" in printed.err
    for name in ("fig6.png", "sim2real.md", "sim2real.csv", "sim2real.json"):
        assert (out / name).is_file(), name
    assert (out / "fig6.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with (out / "sim2real.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["policy"] for r in rows] == list(POLICIES)
    for r in rows:
        assert np.isfinite(float(r["final_cost"]))
        assert np.isfinite(float(r["closed_loop_final_error"]))
    data = json.loads((out / "sim2real.json").read_text())
    assert set(data["curves"]) == set(POLICIES)
    for key in ("command", "commit", "device"):
        assert key in data
    assert data["complete"] is True
    assert data["engine"] == "c"  # auto on a CPU-only machine
    assert data["planner"]["planner"] == "sbnc"
    assert data["config"]["mpc_hybrid_start"] == "prior"
    assert "π_SBPC+LM from the prior's plan at every replan." in (out / "sim2real.md").read_text()
    assert "5 iterations of sbnc (open loop)" in (out / "sim2real.md").read_text()
    lm = np.asarray(data["curves_all"]["pi_LM"])
    assert lm.shape == (4, 5)
    # pi_LM does not iterate: each run's curve is one constant, its open-loop cost.
    np.testing.assert_array_equal(lm, lm[:, :1].repeat(5, axis=1))
    np.testing.assert_allclose(lm[:, 0], data["final_all"]["pi_LM"], rtol=1e-6)
    for name in ("pi_SBPC", "pi_SBPC+LM"):
        curve = np.asarray(data["curves_all"][name])
        assert np.all(np.diff(curve, axis=1) <= 0)
    # The SBNC runs under f_real: different models give different costs for one state.
    sbpc = np.asarray(data["final_all"]["pi_SBPC"])
    assert sbpc[0] != sbpc[2]


def test_one_model_without_randomisation_is_f_sim_exactly():
    task = get_task("pendulum")
    real = draw_f_real(task, jax.random.PRNGKey(0), 1, randomize=False)
    nominal = task.nominal_params()
    assert set(real) == set(nominal)
    for name, value in nominal.items():
        np.testing.assert_array_equal(real[name][0], value)
    s0 = task.sample_initial_states(jax.random.PRNGKey(1), 1)
    x = task.nominal_controls()[None] + 0.3
    np.testing.assert_array_equal(
        open_loop_cost(task, s0, x, params_batch=real), open_loop_cost(task, s0, x)
    )
    randomised = draw_f_real(task, jax.random.PRNGKey(0), 3, randomize=True)
    assert not np.allclose(randomised["dof_damping"][0], nominal["dof_damping"])


def test_open_loop_results_are_handed_over_before_the_closed_loop(checkpoint):
    seen = []

    def on_open_loop(raw):
        # A snapshot: what a caller would write if the closed loop never finished.
        seen.append(json.loads(json.dumps(raw)))

    config = tiny_config(checkpoint, mpc_steps=2, mpc_iterations=1)
    raw = evaluate(config, progress=False, on_open_loop=on_open_loop)
    assert len(seen) == 1
    partial = seen[0]
    assert partial["closed_loop"] == {}
    assert set(partial["curves_all"]) == set(POLICIES)
    assert partial["curves_all"] == raw["curves_all"]
    assert set(raw["closed_loop"]) == set(POLICIES)


def _run(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


@pytest.fixture
def no_evaluation(monkeypatch):
    import sim2real.evaluate

    monkeypatch.setattr(sim2real.evaluate, "evaluate", lambda *a, **k: pytest.fail("evaluated"))


def test_sizes_past_the_machine_are_refused_before_the_evaluation(
    checkpoint, tmp_path, capsys, no_evaluation
):
    argv = ["sim2real", "--checkpoint", str(checkpoint), "--models", "100000"]
    code, err = _run([*argv, "--states", "100000", "--out", str(tmp_path / "s2r")], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "--models 100000 --states 100000" in err and "TiB of memory" in err
    assert not (tmp_path / "s2r").exists()


@pytest.mark.parametrize(
    ("flags", "needle"),
    [
        (["--seed", "4294967296"], "--seed"),
        (["--seed", "99999999999999999999"], "--seed"),
        (["--mpc-steps", "-3"], "--mpc-steps"),
        (["--models", "0"], "--models"),
        (["--out", ""], "--out"),
        (["--out", "/proc/self/s2r"], "cannot write there"),
    ],
)
def test_bad_input_is_refused_before_the_evaluation(
    flags, needle, checkpoint, capsys, no_evaluation
):
    code, err = _run(["sim2real", "--checkpoint", str(checkpoint), *flags], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert needle in err


def test_f_real_and_the_estimate_noise_follow_the_configured_ranges(tmp_path, capsys):
    crane = get_task("crane")
    path = tmp_path / "crane.pt"
    save_checkpoint(path, make_checkpoint(Prior.zero(crane, hidden=(8,), seed=0), iteration=1))
    key = jax.random.PRNGKey(2)
    published = draw_f_real(crane, key, 3, randomize=True)
    for i, k in enumerate(jax.random.split(key, 3)):
        for name, value in crane.randomize_params(k).items():
            np.testing.assert_array_equal(published[name][i], value)
    weak = CraneRandomization(kv=(0.3, 0.3), hoist_force=(0.15, 0.15), state_noise_std=0.05)
    drawn = draw_f_real(crane, key, 3, randomize=True, ranges=weak)
    kv = np.asarray(drawn["actuator_biasprm"][:, :, 2] / published["actuator_biasprm"][:, :, 2])
    np.testing.assert_allclose(kv, 0.3, rtol=1e-6)

    def config(ranges, models=2, states=2):
        return Sim2RealConfig(
            checkpoint=str(path),
            models=models,
            states=states,
            iterations=1,
            samples=2,
            state_noise=True,
            randomization=ranges,
            mpc_steps=0,
            backend="c",
        )

    # What the policies observe is the true state plus the configured estimate noise (qvel
    # has no renormalised quaternion in it).
    for ranges in (PUBLISHED_RANDOMIZATION, weak):
        runs = draw_runs(config(ranges, models=4, states=16), crane)
        noise = np.asarray(runs.observed.qvel - runs.s0.qvel)
        assert np.std(noise) == pytest.approx(ranges.state_noise_std, rel=0.1)

    # A library call shows no progress unless asked.
    default, changed = (evaluate(config(r)) for r in (PUBLISHED_RANDOMIZATION, weak))
    assert capsys.readouterr() == ("", "")
    assert json.loads(json.dumps(changed["config"]))["randomization"]["kv"] == [0.3, 0.3]
    assert default["config"]["randomization"] == asdict(PUBLISHED_RANDOMIZATION)
    # The zero prior's plan is the nominal one: its cost differs only through f_real.
    lm, lm_weak = (np.asarray(r["final_all"]["pi_LM"]) for r in (default, changed))
    assert np.abs(lm - lm_weak).min() > 1e-3


@pytest.mark.parametrize(
    ("ranges", "needle"),
    [
        (["kv=2,1"], "kv has low 2.0 > high 1.0"),
        (["nope=1,2"], "--range nope: unknown field"),
        (["payload_mass=-1,2"], "payload_mass multipliers must be > 0"),
        (["kv=nan,1"], "kv must be two finite numbers"),
        (["kv"], "'kv' is not FIELD=LOW,HIGH"),
        (["state_noise_std=1,2"], "takes one number"),
    ],
)
def test_bad_randomisation_ranges_exit_2_before_the_evaluation(
    ranges, needle, checkpoint, capsys, no_evaluation, tmp_path
):
    argv = ["sim2real", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "s2r")]
    for item in ranges:
        argv += ["--range", item]
    code, err = _run(argv, capsys)
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "s2r").exists()


def test_ranges_from_the_command_line_reach_both_configs(checkpoint):
    from sbnc_cli import build_parser
    from sbnc_cli.selfplay import COMMAND as SELFPLAY
    from sbnc_cli.sim2real import COMMAND as SIM2REAL

    parser = build_parser()
    args = parser.parse_args(
        [
            "sim2real",
            "--checkpoint",
            str(checkpoint),
            "--range",
            "kv=0.5,2",
            "--range",
            "state_noise_std=0.02",
        ]
    )
    config = SIM2REAL.config(args)
    assert config.randomization.kv == (0.5, 2.0)
    assert config.randomization.state_noise_std == 0.02
    assert config.randomization.payload_mass == (0.5, 2.0)  # the published default stays
    flags = ["--randomize", "--range", "cable_damping=0,0.5", "--ood-range", "kv=0.1,10"]
    args = parser.parse_args(["selfplay", "--out", "r", *flags])
    config = SELFPLAY.config(args)
    assert config.randomize and config.randomization.cable_damping == (0.0, 0.5)
    assert config.ood_randomization.kv == (0.1, 10.0)
    from learning.config import PRESETS

    # Without --randomize each preset keeps its own setting.
    for name, config in PRESETS.items():
        args = parser.parse_args(["selfplay", "--out", "r", "--preset", name])
        assert SELFPLAY.config(args).randomize == config.randomize, name
    args = parser.parse_args(["selfplay", "--out", "r", "--preset", "quick", "--no-randomize"])
    assert not SELFPLAY.config(args).randomize
    # The robust preset starts from the wide ranges; --range edits one field of them.
    args = parser.parse_args(["selfplay", "--out", "r", "--preset", "robust", "--range", "kv=1,3"])
    config = SELFPLAY.config(args)
    assert config.conditioned and config.randomize
    assert config.randomization.kv == (1.0, 3.0) and config.randomization.hoist_force == (0.5, 1.0)


def test_the_planner_flag_picks_the_planner_of_both_planning_policies(checkpoint):
    from sbnc_cli import build_parser
    from sbnc_cli.sim2real import COMMAND as SIM2REAL

    parser = build_parser()
    base = ["sim2real", "--checkpoint", str(checkpoint)]
    default = SIM2REAL.config(parser.parse_args(base))
    assert default.planner == "sbnc"
    assert default.make_planner("pendulum").config_dict()["anneal"] > 0  # the tuned SBNC
    args = parser.parse_args([*base, "--planner", "sbnc-paper", "--samples", "16"])
    planner = SIM2REAL.config(args).make_planner("pendulum")
    settings = planner.config_dict()
    # Alg. 1 as printed: UCB selection, no anneal; --samples still sets N.
    assert settings["planner"] == "sbnc-paper" and settings["anneal"] == 0.0
    assert settings["search"]["selection"]["type"] == "UCB"
    assert settings["num_samples"] == 16
    with pytest.raises(SystemExit) as exc:
        parser.parse_args([*base, "--planner", "sbnc-tuned"])
    assert exc.value.code == 2


def test_a_folder_given_as_checkpoint_is_named_as_one(tmp_path, capsys, no_evaluation):
    code, err = _run(
        ["sim2real", "--checkpoint", str(tmp_path), "--out", str(tmp_path / "o")], capsys
    )
    assert code == 2 and "is a folder, not a checkpoint file" in err, err
    assert not (tmp_path / "o").exists()


def test_summary_reads_iterations_on_the_mean_curve_and_per_run():
    from sim2real.evaluate import summarise

    sbpc = [[4.0, 3.0, 2.0, 1.0], [4.0, 3.0, 2.0, 2.0], [10.0, 9.0, 8.0, 7.0]]
    hybrid = [[1.0, 1.0, 1.0, 1.0], [3.0, 2.0, 2.0, 2.0], [9.0, 9.0, 9.0, 9.0]]
    lm = [0.5, 5.0, 8.0]
    raw = {
        "curves_all": {"pi_LM": [[c] * 4 for c in lm], "pi_SBPC": sbpc, "pi_SBPC+LM": hybrid},
        "final_all": {"pi_LM": lm, "pi_SBPC": [1.0, 2.0, 7.0], "pi_SBPC+LM": [1.0, 2.0, 9.0]},
        "closed_loop": {},
    }
    rows = {r["policy"]: r for r in summarise(raw)}
    # The mean hybrid curve (4.33, 4, 4, 4) never reaches the mean final 3.33...
    assert rows["pi_SBPC+LM"]["iterations_to_pi_SBPC_final"] is None
    # ...while its runs reach their own pi_SBPC finals at 1, 2 and never (5): median 2.
    assert rows["pi_SBPC+LM"]["median_run_iterations_to_pi_SBPC_final"] == 2
    assert rows["pi_SBPC"]["median_run_iterations_to_pi_SBPC_final"] == 4
    # pi_LM beats its run's pi_SBPC in one run of three: the median run never does.
    assert rows["pi_LM"]["median_run_iterations_to_pi_SBPC_final"] is None
    assert rows["pi_SBPC+LM"]["final_cost"] == pytest.approx(4.0)


def test_paired_differences_of_two_runs_on_the_same_cells(tmp_path):
    config = {"checkpoint": "a.pt", "models": 2, "states": 2, "seed": 1000, "planner": "sbnc"}
    lm_new, lm_old = [[1.0, 2.0], [3.0, 4.0]], [[1.5, 1.5], [3.5, 4.5]]
    sbpc = [[2.0, 2.0], [2.0, 2.0]]
    new = {"config": config, "final_all": {"pi_LM": lm_new, "pi_SBPC": sbpc}}
    old = {
        "config": {**config, "checkpoint": "b.pt"},
        "final_all": {"pi_LM": lm_old, "pi_SBPC": sbpc},
    }
    with gzip.open(tmp_path / "new.json.gz", "wt") as f:
        json.dump(new, f)
    (tmp_path / "old.json").write_text(json.dumps(old))
    out = tmp_path / "paired.json"
    done = run_benchmark(
        "sim2real_paired.py",
        str(tmp_path / "new.json.gz"),
        str(tmp_path / "old.json"),
        "--json",
        str(out),
    )
    assert done.returncode == 0, done.stderr
    rows = {r["policy"]: r for r in json.loads(out.read_text())["rows"]}
    diff = np.asarray(lm_new).ravel() - np.asarray(lm_old).ravel()  # -0.5, 0.5, -0.5, -0.5
    assert rows["pi_LM"]["mean_difference"] == pytest.approx(diff.mean())
    assert rows["pi_LM"]["ci95"] == pytest.approx(1.96 * diff.std(ddof=1) / 2)
    assert (rows["pi_LM"]["new_lower"], rows["pi_LM"]["runs"]) == (3, 4)
    assert rows["pi_SBPC"]["mean_difference"] == 0 and rows["pi_SBPC"]["new_lower"] == 0
    assert "| pi_LM | 2.5 | 2.75 |" in done.stdout
    # Runs on other cells do not pair: one line, exit 2, nothing written.
    (tmp_path / "other.json").write_text(json.dumps({**old, "config": {**config, "seed": 7}}))
    out.unlink()
    done = run_benchmark(
        "sim2real_paired.py",
        str(tmp_path / "new.json.gz"),
        str(tmp_path / "other.json"),
        "--json",
        str(out),
    )
    assert done.returncode == 2 and not out.exists()
    assert done.stderr.strip().splitlines() == [
        "sim2real_paired.py: the runs are not on the same cells (they differ in seed)"
    ]
    done = run_benchmark(
        "sim2real_paired.py", str(tmp_path / "missing.json"), str(tmp_path / "old.json")
    )
    assert done.returncode == 2 and "missing.json: not a readable JSON file" in done.stderr
    # The closed loop's numbers pair too, between runs that differ only in the hybrid's
    # closed-loop start; a run without a closed loop is refused.
    loop = {"pi_LM": {"episode_cost": [2.0, 2.0]}, "pi_SBPC+LM": {"episode_cost": [1.0, 3.0]}}
    better = {"pi_LM": {"episode_cost": [2.0, 2.0]}, "pi_SBPC+LM": {"episode_cost": [0.5, 1.0]}}
    (tmp_path / "prior.json").write_text(json.dumps({**new, "closed_loop": loop}))
    (tmp_path / "better.json").write_text(
        json.dumps(
            {**new, "config": {**config, "mpc_hybrid_start": "better"}, "closed_loop": better}
        )
    )
    pair = [str(tmp_path / "better.json"), str(tmp_path / "prior.json")]
    done = run_benchmark("sim2real_paired.py", *pair, "--measure", "episode_cost")
    assert done.returncode == 0, done.stderr
    # Differences -0.5 and -2: 1.96 x 1.06 / sqrt(2) = 1.47.
    assert "| pi_SBPC+LM | 0.75 | 2 | -1.25 ± 1.5 | 2 of 2 |" in done.stdout
    assert "| pi_LM | 2 | 2 | +0 ± 0 | 0 of 2 |" in done.stdout
    done = run_benchmark(
        "sim2real_paired.py", *pair[:1], str(tmp_path / "old.json"), "--measure", "episode_cost"
    )
    assert done.returncode == 2 and "a run has no closed loop" in done.stderr


def test_hybrid_iterations_binned_by_the_priors_gap(tmp_path):
    # Four runs, pi_SBPC's final 1.0 each re-simulated; the prior starts at 0.99, 1.01, 1.03
    # and 1.2. The second run's pi_SBPC search ends at 0.995, which is what its hybrid must
    # reach, as sbnc sim2real reads it.
    sbpc = [[1.0, 1.0], [1.0, 1.0]]
    sbpc_curves = [
        [2.0, 1.5, 1.2, 1.0],
        [2.0, 1.5, 1.2, 0.995],
        [2.0, 1.5, 1.2, 1.0],
        [2.0, 1.5, 1.2, 1.0],
    ]
    lm = [[0.99, 1.01], [1.03, 1.2]]
    hybrid = [
        [0.99, 0.98, 0.97, 0.96],  # reached at iteration 1
        [1.01, 1.0, 0.99, 0.99],  # at 3
        [1.03, 1.02, 1.01, 1.0],  # at 4
        [1.2, 1.1, 1.05, 1.02],  # never: T + 1 = 5
    ]
    run = {
        "config": {"seed": 0},
        "final_all": {"pi_LM": lm, "pi_SBPC": sbpc, "pi_SBPC+LM": sbpc},
        "curves_all": {"pi_LM": hybrid, "pi_SBPC": sbpc_curves, "pi_SBPC+LM": hybrid},
    }
    (tmp_path / "run.json").write_text(json.dumps(run))
    out = tmp_path / "bins.json"
    args = [str(tmp_path / "run.json"), "--edges", "1,1.02", "--within", "2", "--json", str(out)]
    done = run_benchmark("hybrid_by_prior_gap.py", *args)
    assert done.returncode == 0, done.stderr
    result = json.loads(out.read_text())["results"][str(tmp_path / "run.json")]
    assert result["median_iterations"] == 3.5  # of 1, 3, 4, 5
    rows = [(b["low"], b["high"], b["runs"], b["median_iterations"]) for b in result["bins"]]
    assert rows == [(None, 1.0, 1, 1.0), (1.0, 1.02, 1, 3.0), (1.02, None, 2, 4.5)]
    assert [b["share_within"] for b in result["bins"]] == [1.0, 0.0, 0.0]
    assert "| [1.02, ) | 2 | 4.5 | 0.00 |" in done.stdout
    # An existing --json file is kept, and a result without the hybrid's curves is refused:
    # one line, exit 2.
    done = run_benchmark("hybrid_by_prior_gap.py", *args)
    assert done.returncode == 2 and "already exists" in done.stderr
    del run["curves_all"]
    (tmp_path / "old.json").write_text(json.dumps(run))
    done = run_benchmark("hybrid_by_prior_gap.py", str(tmp_path / "old.json"))
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"hybrid_by_prior_gap.py: {tmp_path / 'old.json'}: no per-run curves of pi_SBPC and "
        "pi_SBPC+LM (curves_all)"
    ]


def test_prior_on_runs_costs_other_priors_on_a_results_own_runs(checkpoint, tmp_path):
    raw = evaluate(tiny_config(checkpoint, mpc_steps=0, models=2), progress=False)
    result = tmp_path / "s2r.json"
    result.write_text(json.dumps(raw))
    # A second prior: other weights, so its plans and costs differ from the first's.
    other = Prior.zero(get_task("pendulum"), hidden=(8,), seed=0)
    with torch.no_grad():
        for p in other.net.parameters():
            p.add_(0.5)
    other_path = tmp_path / "other.pt"
    save_checkpoint(other_path, make_checkpoint(other, iteration=1))
    other_raw = evaluate(
        tiny_config(other_path, mpc_steps=0, models=2, iterations=1), progress=False
    )
    out = tmp_path / "scored.json"
    args = ["--result", str(result), "--checkpoint", f"own={checkpoint}"]
    # Several results may follow one --result; a copy of the result scores as the result.
    copy = tmp_path / "copy.json"
    copy.write_text(result.read_text())
    done = run_benchmark(
        "prior_on_runs.py",
        *args[:2],
        str(copy),
        *args[2:],
        "--checkpoint",
        f"other={other_path}",
        "--per-model",
        "--json",
        str(out),
    )
    assert done.returncode == 0, done.stderr
    everything = json.loads(out.read_text())["results"]
    assert list(everything) == [str(result), str(copy)]
    assert everything[str(copy)] == everything[str(result)]
    scored = everything[str(result)]
    own, second = scored["checkpoints"]["own"], scored["checkpoints"]["other"]
    stored = np.asarray(raw["final_all"]["pi_LM"])
    # Redrawn on the same engine, the result's own prior costs what the result stored...
    np.testing.assert_allclose(own["costs"], stored, rtol=1e-6)
    assert scored["stored_pi_LM"] == pytest.approx(stored.mean())
    # ...and another prior costs what its own evaluation of the same runs gives.
    np.testing.assert_allclose(second["costs"], other_raw["final_all"]["pi_LM"], rtol=1e-6)
    assert second["costs"] != own["costs"]
    sbpc = np.mean(raw["final_all"]["pi_SBPC"])
    assert second["ratio"] == pytest.approx(np.mean(second["costs"]) / sbpc)
    d = np.subtract(second["costs"], own["costs"])
    assert second["minus_first"]["mean_difference"] == pytest.approx(d.mean())
    assert second["minus_first"]["new_lower"] == int((d < 0).sum())
    # Per f_real model: its runs are consecutive; the pendulum's randomisation draws nothing.
    sbpc_runs = np.asarray(raw["final_all"]["pi_SBPC"]).reshape(2, -1)
    models = scored["models"]
    assert [row["model"] for row in models] == [0, 1]
    for row, base, costs in zip(
        models, sbpc_runs, np.reshape(second["costs"], (2, -1)), strict=True
    ):
        assert row["pi_SBPC"] == pytest.approx(base.mean())
        assert row["ratio"]["other"] == pytest.approx(costs.mean() / base.mean())
        assert row["drawn"] == {}
    assert "    model 1: own " in done.stdout
    # Bad input: one line, exit 2, and an existing --json is kept.
    before = out.read_text()
    done = run_benchmark("prior_on_runs.py", *args, "--json", str(out))
    assert done.returncode == 2 and "exists; it is not overwritten" in done.stderr
    assert out.read_text() == before
    done = run_benchmark("prior_on_runs.py", "--result", str(result), "--checkpoint", "x.pt")
    assert done.returncode == 2 and "expected NAME=PATH" in done.stderr
    done = run_benchmark("prior_on_runs.py", *args[:2], "--checkpoint", "a=missing.pt")
    assert done.returncode == 2 and "no such file: missing.pt" in done.stderr


def test_the_warm_start_benchmark_replans_the_evaluations_own_runs(checkpoint, tmp_path):
    config = tiny_config(checkpoint, mpc_steps=0)
    raw = evaluate(config, progress=False)
    out = tmp_path / "warm.json"
    sizes = ["--models", "1", "--states", "2", "--iterations", "3", "--samples", "4"]
    done = run_benchmark(
        "hybrid_warm_start.py",
        "--checkpoint",
        str(checkpoint),
        *sizes,
        "--backend",
        "c",
        "--variant",
        "base",
        "--variant",
        "noise_level=0.05",
        "--json",
        str(out),
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(out.read_text())
    base, smaller = result["variants"]
    # base is the hybrid that sbnc sim2real runs, on the same runs.
    np.testing.assert_allclose(result["pi_SBPC"]["curve"], raw["curves_all"]["pi_SBPC"])
    np.testing.assert_allclose(base["curve"], raw["curves_all"]["pi_SBPC+LM"])
    np.testing.assert_allclose(base["final"], raw["final_all"]["pi_SBPC+LM"])
    assert smaller["planner"]["noise_level"] == 0.05 != base["planner"]["noise_level"]
    assert smaller["curve"] != base["curve"]
    target = np.asarray(raw["curves_all"]["pi_SBPC"])[:, -1]
    its = iterations_to_threshold(np.asarray(smaller["curve"]), target)
    assert smaller["median_run_iterations"] == np.median(its)
    assert smaller["share_within_10"] == np.mean(its <= 10)
    # A field the planner does not take: one line, exit 2, before anything is planned.
    done = run_benchmark(
        "hybrid_warm_start.py", "--checkpoint", str(checkpoint), *sizes, "--variant", "nope=1"
    )
    assert done.returncode == 2 and "unknown argument 'nope'" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and "pi_SBPC" not in done.stdout
    done = run_benchmark(
        "hybrid_warm_start.py", "--checkpoint", str(checkpoint), "--variant", "from_depth=0.5"
    )
    assert done.returncode == 2 and "from_depth must be a whole number" in done.stderr


def test_the_hybrids_closed_loop_may_start_each_replan_from_the_better_plan(checkpoint, tmp_path):
    prior, better = (
        evaluate(
            tiny_config(
                checkpoint, iterations=1, mpc_steps=3, mpc_iterations=1, mpc_hybrid_start=start
            ),
            progress=False,
        )
        for start in HYBRID_STARTS
    )
    # Only the hybrid's closed loop changes.
    assert better["curves_all"] == prior["curves_all"]
    for name in ("pi_LM", "pi_SBPC"):
        assert better["closed_loop"][name] == prior["closed_loop"][name]
    assert better["closed_loop"]["pi_SBPC+LM"] != prior["closed_loop"]["pi_SBPC+LM"]
    write_outputs(tmp_path, better, summarise(better), {})
    assert "π_SBPC+LM from the better of the prior's plan" in (tmp_path / "sim2real.md").read_text()
    assert Sim2RealConfig().mpc_hybrid_start == "better"
    with pytest.raises(ValueError, match="mpc_hybrid_start must be one of prior, better"):
        Sim2RealConfig(mpc_hybrid_start="best")


@pytest.mark.parametrize("backend_name", ["c", "mjx"])
def test_the_better_start_keeps_each_runs_lower_cost_plan(backend_name):
    from sbnc.backends import get_backend

    task = get_task("pendulum")
    backend = get_backend(backend_name)
    states = task.sample_initial_states(jax.random.PRNGKey(0), 6)
    params = jax.tree.map(lambda a: np.broadcast_to(a, (6, *a.shape)), task.nominal_params())
    mine, theirs = (
        task.clip_controls(
            task.nominal_controls()
            + jax.random.normal(jax.random.PRNGKey(k), (6, *task.nominal_controls().shape))
        )
        for k in (1, 2)
    )
    chosen = np.asarray(lower_cost_plans(task, backend, states, mine, theirs, params))
    ours = np.asarray(open_loop_cost(task, states, mine, backend, params))
    others = np.asarray(open_loop_cost(task, states, theirs, backend, params))
    keep = ours < others
    assert 0 < keep.sum() < keep.size  # both choices are exercised
    np.testing.assert_array_equal(chosen[keep], np.asarray(mine)[keep])
    np.testing.assert_array_equal(chosen[~keep], np.asarray(theirs)[~keep])


def test_quick_self_play_plans_as_long_as_the_quick_evaluation():
    # The README's quick numbers rest on dataset plans as long as the search they are scored
    # against: shorter ones left the hybrid short of pi_SBPC's final cost on other seeds.
    from learning.config import PRESETS as SELFPLAY_PRESETS
    from sim2real.evaluate import PRESETS as EVALUATION_PRESETS

    quick = SELFPLAY_PRESETS["quick"]
    assert quick.planner_iterations == EVALUATION_PRESETS["quick"].iterations
