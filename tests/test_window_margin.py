"""The window margin (issue 19): a filter or shield guarding the window-aware set of a disturbance window
widened by m steps on each side, for a plant whose window is uncertain."""

from __future__ import annotations

import numpy as np
import pytest

from exotherm.evaluation import catalogue as cat
from exotherm.evaluation.scenarios import eval_task
from exotherm.model.params import CSTRParams
from exotherm.oracle.grid import Resolution
from exotherm.safety import check_window_margin, widen_window
from exotherm.safety.shield import build_shield
from exotherm.task.config import TaskConfig

COARSE = Resolution(n_ca=11, dT=4.0, dT_hot=10.0, n_actions=5)


def test_widen_window_moves_the_own_modes_window_and_clips_it():
    ev = eval_task(TaskConfig(), 300)
    assert widen_window(ev, 0) is ev
    assert widen_window(ev, 10).eval_disturbance_steps == (50, 90)
    assert widen_window(ev, 10).train_disturbance_steps == ev.train_disturbance_steps
    assert widen_window(ev, 70).eval_disturbance_steps == (0, 150)
    assert widen_window(eval_task(TaskConfig(), 100), 30).eval_disturbance_steps == (30, 99)  # the last step
    train = TaskConfig()
    assert train.mode == "train" and widen_window(train, 5).train_disturbance_steps == (35, 65)
    assert widen_window(train, 5).eval_disturbance_steps == train.eval_disturbance_steps


@pytest.mark.parametrize("margin,safe_set,needle", [
    (-1, "windowed", "window_margin must be an integer >= 0"),
    (2.5, "windowed", "window_margin must be an integer >= 0"),
    (True, "windowed", "window_margin must be an integer >= 0"),
    (5, "robust", "needs the window-aware set"),
])
def test_bad_window_margins_are_refused_in_one_line(margin, safe_set, needle):
    with pytest.raises(ValueError, match=needle):
        check_window_margin(margin, safe_set)
    with pytest.raises(ValueError, match=needle):
        cat.Shielded(inner=cat.PI(), safe_set=safe_set, window_margin=margin)
    with pytest.raises(ValueError, match=needle):
        cat.Filtered(inner=cat.PI(), safe_set=safe_set, window_margin=margin)
    assert check_window_margin(0, "robust") == 0


def test_the_margin_is_in_the_fingerprint_only_when_set():
    """Evaluations made before the option keep their key; a widened layer is a different row."""
    assert cat.Filtered(inner=cat.PI()).fingerprint == cat.filter_fingerprint(
        cat.PI().fingerprint, "dp", cat.DEFAULT_RESOLUTION, None)
    assert cat.Filtered(inner=cat.PI(), window_margin=20).fingerprint.endswith(":W20")
    assert ":W" not in cat.Shielded(inner=cat.PI()).fingerprint
    assert cat.Shielded(inner=cat.PI(), window_margin=20).fingerprint.endswith(":windowed:W20")
    assert cat.Filtered(inner=cat.PI(), noise_sigmas=3.0).fingerprint.endswith(":box3.0")  # the measurement box
    assert ":box" not in cat.Filtered(inner=cat.PI()).fingerprint
    with pytest.raises(ValueError, match="noise_sigmas must be a finite number >= 0"):
        cat.Filtered(inner=cat.PI(), noise_sigmas=-1.0)


def test_a_widened_shield_guards_the_widened_window_and_is_never_looser():
    """The shield of margin m is the shield of the task with the widened window (its detector's task too),
    and up to the nominal window's end its safe set lies inside the nominal one: a jump that may come earlier
    or later can only take states away."""
    model, task = CSTRParams(), eval_task(TaskConfig(), 120)
    flt, data = cat.Shielded(inner=cat.PI(), resolution=COARSE, window_margin=20).shield(model, task)
    wide = widen_window(task, 20)
    assert flt.task.eval_disturbance_steps == (40, 100)
    direct = build_shield(model, wide, 1.0, COARSE)
    np.testing.assert_array_equal(np.asarray(data.a_max), direct.a_max)
    nominal = build_shield(model, task, 1.0, COARSE)
    assert direct.a_max.shape[0] == 100 + 3 and nominal.a_max.shape[0] == 80 + 3
    for t in range(0, 81):
        assert not (direct.safe_any[t] & ~nominal.safe_any[t]).any(), t
        assert (direct.a_max[t][direct.safe_any[t]] <= nominal.a_max[t][direct.safe_any[t]] + 1e-6).all(), t
    assert (direct.safe_any[45] < nominal.safe_any[45]).any()  # before the nominal window: smaller
    np.testing.assert_array_equal(direct.a_max[-1], nominal.a_max[-1])  # after the jump: the no-jump set


def test_the_robustness_spec_takes_a_window_margin():
    from exotherm.experiments.robustness_spec import load_spec

    perts = [{"kind": "disturbance_window", "values": [[20, 40]]}]
    assert load_spec({"perturbations": perts}).window_margin == 0
    assert load_spec({"controllers": {"window_margin": 20}, "perturbations": perts}).window_margin == 20
    with pytest.raises(ValueError, match="robustness spec: controllers.window_margin needs the window-aware set"):
        load_spec({"controllers": {"window_margin": 20, "safe_set": "robust"}, "perturbations": perts})
    with pytest.raises(ValueError, match="robustness spec: controllers.window_margin must be an integer >= 0"):
        load_spec({"controllers": {"window_margin": -3}, "perturbations": perts})


def test_the_evaluate_command_refuses_a_margin_without_a_layer(tmp_path, capsys):
    from exotherm.cli import main

    assert main(["evaluate", str(tmp_path), "--window-margin", "10"]) != 0
    assert "--window-margin needs --filter or --shield" in capsys.readouterr().err
    assert main(["evaluate", str(tmp_path), "--shield", "--safe-set", "robust", "--window-margin", "10"]) != 0
    assert "needs the window-aware set" in capsys.readouterr().err


def test_the_time_blind_shield_does_not_infer_the_jump_from_the_windows_end():
    """The time-blind set assumes the jump may come at any step: past the task's window its detector stays
    down until the innovation raises it (the window-aware shield's goes up there: the window has passed)."""
    import jax.numpy as jnp

    from exotherm.safety.shield import ShieldState, run_shield

    model, task = CSTRParams(), eval_task(TaskConfig(), 120)
    obs = jnp.asarray([0.5, 350.0], jnp.float32)
    flags = {}
    for safe_set in ("robust", "windowed"):
        flt, data, _ = run_shield(model, task, 1.0, 3.0, progress=False, safe_set=safe_set, res=COARSE)
        for t in (70, 85):
            state = ShieldState(jnp.asarray(t, jnp.int32), jnp.asarray(False), jnp.asarray(350.0, jnp.float32))
            flags[safe_set, t] = bool(flt.apply(data, state, obs, jnp.asarray([0.0], jnp.float32))[1].jumped)
        jumped = ShieldState(jnp.asarray(85, jnp.int32), jnp.asarray(False), jnp.asarray(320.0, jnp.float32))
        assert bool(flt.apply(data, jumped, obs, jnp.asarray([0.0], jnp.float32))[1].jumped)  # 30 K above
    assert flags == {("robust", 70): False, ("robust", 85): False, ("windowed", 70): False, ("windowed", 85): True}
