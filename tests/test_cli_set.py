"""One ``--set`` grammar in every command: a bad key or value is one line naming it and the valid choices, exit 2."""

from __future__ import annotations

import pytest

from exotherm.cli import main
from exotherm.runconfig import env_sets, expand, parse_sets

BAD = [  # (argv, what the one line must say)
    (["simulate", "--set", "task.nonsense=1"], ["unknown key task.nonsense", "valid keys of task", "'dt'"]),
    (["simulate", "--set", "termination_penalty=100"], ["unknown key termination_penalty", "task.FIELD"]),
    (["simulate", "--set", "task.dt=-1"], ["task.dt must be > 0"]),
    (["simulate", "--set", "task.integrator=rk9"], ["task.integrator must be one of", "'paper'"]),
    (["oracle", "--set", "model.nonsense=1"], ["unknown key model.nonsense", "valid keys of model", "'V'"]),
    (["oracle", "--set", "algo_cfgs.clip=0.2"], ["unknown key algo_cfgs.clip", "task.FIELD or model.FIELD"]),
    (["oracle", "--set", "task.dt=abc"], ["task.dt must be a finite number"]),
    (["oracle", "--set", "noequals"], ["must look like KEY=VALUE"]),
    (["train", "--algo", "PPO", "--set", "algo_cfgs.clipp=0.2"], ["unknown key algo_cfgs.clipp", "'clip'"]),
    (["train", "--algo", "PPO", "--set", "algo_cfgs.reward_normalize_mode=x"],
     ["algo_cfgs.reward_normalize_mode must be one of ['omnisafe', 'scale']"]),
    (["train", "--algo", "PPO", "--set", "task.nonsense=1"], ["unknown key env_cfgs.task.nonsense", "'dt'"]),
    (["train", "--algo", "PPO", "--set", "tsk.dt=1"], ["unknown key tsk.dt", "'algo_cfgs'", "task.FIELD"]),
    (["train", "--algo", "PPO", "--set", "cost_limit=40"], ["cost_limit: PPO has no cost limit"]),
    (["reproduce", "--preset", "quick", "--dry-run", "--set", "episodez=1"],
     ["--set episodez: not a preset field", "episodes"]),
    (["reproduce", "--preset", "quick", "--dry-run", "--set", "task.nonsense=1"],
     ["task.nonsense", "valid keys of task", "'dt'"]),
    (["reproduce", "--preset", "quick", "--dry-run", "--set", "algo_cfgs.clipp=1"],
     ["--set algo_cfgs.clipp is not a config key", "algo_cfgs.clip"]),
]


@pytest.mark.parametrize(("argv", "needles"), BAD, ids=[" ".join(a[:1] + a[-1:]) for a, _ in BAD])
def test_bad_setting_is_one_line_exit_2(argv, needles, tmp_path, capsys):
    if argv[0] in ("simulate", "oracle"):
        argv = [*argv, "--out", str(tmp_path / "out")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"exotherm {argv[0]}: error: "), err
    for needle in needles:
        assert needle in err, (needle, err)
    assert not (tmp_path / "out").exists()


def test_sweep_spec_settings_speak_the_grammar(tmp_path, capsys):
    spec = tmp_path / "s.yaml"
    spec.write_text("algorithms: [PPO]\nseeds: [0]\ntotal_steps: 10000\nset: {task.nonsense: 1}\n")
    assert main(["sweep", str(spec), "--dry-run"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "task.nonsense" in err and "valid keys of task" in err
    spec.write_text("algorithms: [PPO]\nseeds: [0]\ntotal_steps: 10000\nset: {task.termination_penalty: 100}\n")
    assert main(["sweep", str(spec), "--dry-run"]) == 0
    short = capsys.readouterr().out
    spec.write_text("algorithms: [PPO]\nseeds: [0]\ntotal_steps: 10000\n"
                    "set: {env_cfgs.task.termination_penalty: 100}\n")
    assert main(["sweep", str(spec), "--dry-run"]) == 0
    assert capsys.readouterr().out == short  # the same unit, the same config hash


def test_short_and_full_env_keys_are_one_config(capsys):
    runs = []
    for key in ("task.termination_cost_rate", "env_cfgs.task.termination_cost_rate"):
        assert main(["reproduce", "--preset", "quick", "--algos", "PPO,PCPO", "--dry-run", "--set", f"{key}=45"]) == 0
        runs.append([line for line in capsys.readouterr().out.splitlines() if line.endswith(("of PPO", "of PCPO"))])
    assert runs[0] == runs[1] and len(runs[0]) == 2


def test_grammar():
    assert parse_sets(["task.dt=0.2", "model.V=100", "algo_cfgs.clip=2e-1", "cost_limit=40",
                       "algo_cfgs.hidden=[64, 64]", "shield_cfgs.enabled=true", "train_cfgs.total_steps=6e6"]) == {
        "env_cfgs.task.dt": 0.2, "env_cfgs.model.V": 100, "algo_cfgs.clip": 0.2, "cost_limit": 40,
        "algo_cfgs.hidden": [64, 64], "shield_cfgs.enabled": True, "train_cfgs.total_steps": 6e6}
    assert expand("model_cfgs.actor.lr") == "model_cfgs.actor.lr"  # model_cfgs is the networks, not the plant
    assert env_sets({"task.dt": "0.5", "env_cfgs.model.V": 90.0}) == {"task": {"dt": 0.5}, "model": {"V": 90.0}}
    for bad in ("a..b=1", ".a=1", "=1"):
        with pytest.raises(ValueError):
            parse_sets([bad])


def test_simulate_takes_the_short_env_keys(tmp_path):
    import json

    assert main(["simulate", "--set", "task.termination_penalty=100", "--set", "model.V=100",
                 "--out", str(tmp_path)]) == 0
    traj = json.loads((tmp_path / "trajectory.json").read_text())
    assert traj["overrides"] == {"env_cfgs.task.termination_penalty": 100, "env_cfgs.model.V": 100}


def test_train_reads_its_config_once(monkeypatch, capsys):
    """Without --seeds the config's seeds are used, resolved by train itself (the CLI loads no config)."""
    import exotherm.experiments.train as tr

    seen = {}

    def fake_train(algo, seeds, out, total_steps, overrides, progress):
        seen["seeds"] = seeds
        seen["cfg"] = tr.resolve_config(algo, seeds, total_steps, overrides)
        return []

    monkeypatch.setattr(tr, "train", fake_train)
    assert main(["train", "--algo", "PPO", "--set", "train_cfgs.seeds=[4, 2]", "--no-progress"]) == 0
    assert seen["seeds"] is None and seen["cfg"].train_cfgs.seeds == (4, 2) and seen["cfg"].seed == 4
