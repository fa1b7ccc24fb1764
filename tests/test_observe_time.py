"""``TaskConfig.observe_time`` (beyond the paper): the clock t / horizon as the observation's last
column in the NumPy, Gymnasium, JAX envs and the evaluation protocol; off by default.  That every
array module steps the same clock is tested once, on the shared stepper (tests/test_episode.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from exotherm.cli import main
from exotherm.envs import jax_env
from exotherm.envs.cstr_env import UnstableCSTREnv
from exotherm.envs.jax_env import CSTRJaxEnv, EnvParams
from exotherm.envs.vector_env import CSTRVectorEnv
from exotherm.evaluation import controllers, protocol, scenarios
from exotherm.model.params import CSTRParams
from exotherm.rundir import layout
from exotherm.rundir.policy_file import save_policy_npz
from exotherm.task import core
from exotherm.task.config import TaskConfig
from fake_runs import OBS_MEAN, OBS_STD, make_run, p_policy_layers

CLOCK = TaskConfig(observe_time=True)
H = 40  # a short horizon keeps the episodes fast
X0, K = (0.8, 352.0), 20


def _actions(n=H, seed=0):
    return np.random.default_rng(seed).uniform(-0.6, 0.2, n)


def test_config_default_obs_dim_and_validation():
    assert TaskConfig().observe_time is False
    assert TaskConfig().obs_dim == 3 and TaskConfig(observe_previous_action=False).obs_dim == 2
    assert CLOCK.obs_dim == 4 and TaskConfig(observe_previous_action=False, observe_time=True).obs_dim == 3
    assert TaskConfig(observe_time=np.bool_(True)).observe_time is True  # NumPy bools from YAML/arrays
    with pytest.raises(ValueError, match="observe_time"):
        TaskConfig(observe_time=1)
    assert "observe_time" in jax_env.STATIC_TASK_FIELDS  # it changes the observation's shape


@pytest.mark.parametrize("prev", [True, False])
def test_core_observe_appends_the_clock_last(prev):
    n = 7
    t = np.arange(n, dtype=np.int32) * 50
    s = core.CSTRState(ca=np.full(n, 0.35), T=np.full(n, 360.0), prev_action=np.full(n, 0.25), t=t,
                       disturbance_step=np.zeros(n, np.int32))
    noise = np.random.default_rng(0).standard_normal((n, 2))
    base = TaskConfig(observe_previous_action=prev)
    off, on = core.observe(s, noise, base), core.observe(s, noise, base.replace(observe_time=True))
    assert on.shape == (n, off.shape[1] + 1)
    assert np.array_equal(on[:, :-1], off)  # the other columns are untouched
    np.testing.assert_array_equal(on[:, -1], t / 300)


@pytest.mark.parametrize("prev", [True, False])
def test_gym_env_clock_column_and_space(prev):
    task = CLOCK.replace(observe_previous_action=prev, horizon=H, mode="eval")
    env = UnstableCSTREnv(task=task)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0, options={"initial_state": X0, "disturbance_step": K})
    assert env.observation_space.shape == (task.obs_dim,) and obs[-1] == 0.0
    ref = UnstableCSTREnv(task=task.replace(observe_time=False))  # same seed: the same noise and states
    ref_obs, _ = ref.reset(seed=0, options={"initial_state": X0, "disturbance_step": K})
    assert np.array_equal(obs[:-1], ref_obs)
    for k, a in enumerate(_actions(), 1):
        obs, _, term, trunc, _ = env.step(np.array([a]))
        ref_obs, *_ = ref.step(np.array([a]))
        assert obs.dtype == np.float32 and obs[-1] == np.float32(k / H) and np.array_equal(obs[:-1], ref_obs)
        assert env.observation_space.contains(obs)
        if term or trunc:
            break
    assert trunc and obs[-1] == 1.0


def test_vector_env_clock_column_and_auto_reset():
    env = CSTRVectorEnv(3, task=CLOCK.replace(horizon=5, mode="eval"))  # eval: no early termination
    obs, _ = env.reset(seed=1)
    assert obs.shape == (3, 4) and np.all(obs[:, -1] == 0.0)
    for k in range(1, 6):
        obs, _, term, trunc, _ = env.step(np.zeros((3, 1)))
        assert np.all(obs[:, -1] == np.float32(k / 5)) and not term.any() and trunc.all() == (k == 5)
        assert env.observation_space.contains(obs)
    obs, *_ = env.step(np.zeros((3, 1)))  # next-step auto-reset: a fresh episode's clock
    assert np.all(obs[:, -1] == 0.0)


def test_jax_auto_reset_restarts_the_clock():
    env = CSTRJaxEnv()
    params = EnvParams(task=CLOCK.replace(horizon=3, mode="eval"))
    obs, state = env.reset(jax.random.PRNGKey(0), params)
    assert obs.shape == (params.task.obs_dim,) and obs.dtype == jnp.float32 and float(obs[-1]) == 0.0
    for k in (1, 2):
        obs, state, *_ = env.step(jax.random.PRNGKey(k), state, jnp.zeros(1), params)
        assert float(obs[-1]) == pytest.approx(k / 3, rel=1e-6)
    obs, state, _, _, _, trunc, info = env.step(jax.random.PRNGKey(3), state, jnp.zeros(1), params)
    assert bool(trunc) and float(obs[-1]) == 0.0 and int(state.t) == 0


class _ClockReader:
    """A Python controller that acts a = 2 * clock - 1 and records what it saw."""

    name = "clock"

    def reset(self, episode, scen):
        self.seen = []

    def act(self, obs):
        self.seen.append(np.asarray(obs).copy())
        return 2.0 * float(obs[-1]) - 1.0


def test_protocol_observation_carries_the_clock():
    """The protocol's JAX and NumPy rollouts both give the controller the clock as the last entry."""
    model, task = CSTRParams(), scenarios.eval_task(CLOCK, horizon=H)
    scen = scenarios.make_scenarios(3, 2, task)
    want = 2.0 * np.arange(H) / H - 1.0
    jx = protocol.rollout(controllers.from_act("clock", lambda o: 2.0 * o[..., -1:] - 1.0), scen, model, task)
    py = protocol.rollout(_ClockReader(), scen, model, task)
    for rows in (jx, py):
        np.testing.assert_allclose(rows["action"], np.broadcast_to(want, (2, H)), rtol=1e-6, atol=1e-6)
    # without the clock the same controller reads T or a_prev instead (a different rollout)
    off = protocol.rollout(controllers.from_act("clock", lambda o: 2.0 * o[..., -1:] - 1.0), scen, model,
                           task.replace(observe_time=False))
    assert not np.allclose(off["action"], jx["action"])


def _clock_run(root, seed=0):
    """A fake PPO run trained with the clock: a P controller on T that ignores the clock (weight 0)."""
    run = make_run(root, "PPO", seed, 0.3, task={"observe_time": True})
    layers = p_policy_layers(0.3)
    layers[0]["w"] = np.vstack([layers[0]["w"], np.zeros((1, 1), np.float32)])
    save_policy_npz(run / layout.POLICY_FILE, layers, obs_mean=np.r_[OBS_MEAN, 0.5].astype(np.float32),
                    obs_std=np.r_[OBS_STD, 0.3].astype(np.float32), obs_count=1000)
    return run


def test_a_clock_policy_evaluates_through_the_cli(tmp_path, capsys):
    run = _clock_run(tmp_path / "runs")
    plain = make_run(tmp_path / "plain", "PPO", 0, 0.3)
    assert main(["evaluate", str(run), "--episodes", "2"]) == 0
    assert main(["evaluate", str(plain), "--episodes", "2"]) == 0
    import pandas as pd

    got = pd.read_parquet(run / layout.EVAL_DIR / layout.EPISODES_FILE)
    ref = pd.read_parquet(plain / layout.EVAL_DIR / layout.EPISODES_FILE)
    # the clock's weight is 0, so the episodes are those of the same policy without the clock
    num = [c for c in ref.columns if pd.api.types.is_float_dtype(ref[c])]
    np.testing.assert_allclose(got[num].to_numpy(), ref[num].to_numpy(), rtol=1e-5, atol=1e-5)


def test_policy_without_the_clock_is_refused_for_a_clock_task(tmp_path, capsys):
    run = make_run(tmp_path / "runs", "PPO", 0, 0.3, task={"observe_time": True})  # 3-input policy
    assert main(["evaluate", str(run)]) == 2
    err = capsys.readouterr().err
    assert "3 observation entries" in err and "gives 4" in err and "observe_time=True" in err


def test_model_based_consumers_ignore_a_trailing_clock():
    """The predictive filter reads [C_A, T] only; the NMPC reads a_prev from column 2 only when the task
    observes it (a 3-entry [C_A, T, clock] is not [C_A, T, a_prev])."""
    from exotherm.control.mpc import NMPC
    from exotherm.model.dynamics import steady_state
    from exotherm.safety.filter import PredictiveSafetyFilter

    p, task = CSTRParams(), CLOCK.replace(mode="eval")
    f = PredictiveSafetyFilter(p, task, horizon=10)
    f.reset()
    assert f.filter([0.5, 320.0, 0.0, 0.3], 0.3)[0] == f.filter([0.5, 320.0, 0.0], 0.3)[0] == 0.3
    ca_ss, _ = steady_state(360.0, p)
    lit = task.replace(observe_previous_action=False)

    def two_steps(t, extra):  # the second step uses a_prev (the first one's smoothness term is zero)
        m = NMPC(p, t, horizon=10)
        m.reset()
        a1 = m.act([ca_ss, 362.0, *extra(0.0, 0.0)])
        return a1, m.act([ca_ss, 361.0, *extra(a1, 1 / 300)])

    ref = two_steps(lit, lambda a, c: [])
    assert two_steps(lit, lambda a, c: [c]) == ref  # [C_A, T, clock]: the clock is not read as a_prev
    assert two_steps(task, lambda a, c: [a, c]) == ref  # [C_A, T, a_prev, clock]: the observed a_prev


def test_set_on_the_command_line_and_the_engine_input_size():
    from exotherm.runconfig import load_config, to_dict

    cfg = load_config("PPO", ["env_cfgs.task.observe_time=true"])
    assert cfg.env_cfgs.task.observe_time is True and cfg.env_cfgs.env_params().task.obs_dim == 4
    assert to_dict(cfg)["env_cfgs"]["task"]["observe_time"] is True  # written to config.yaml
    assert load_config("PPO").env_cfgs.task.observe_time is False
    with pytest.raises(ValueError, match="observe_time"):
        load_config("PPO", ["env_cfgs.task.observe_time=3"])


@pytest.mark.slow  # ~20 s, the engine's compilation (the experiment in docs/results/clock trains it for real)
def test_engine_trains_a_clock_policy(tmp_path):
    """The engine's network input and observation normaliser follow obs_dim; the policy acts in the env."""
    import exotherm
    from exotherm.experiments.train import train
    from exotherm.rundir.policy_file import read_policy

    over = {"algo_cfgs.steps_per_epoch": 300, "algo_cfgs.update_iters": 2, "logger_cfgs.use_tensorboard": False,
            "env_cfgs.task.observe_time": True}
    train("PPO", seeds=[0], out=tmp_path, total_steps=600, overrides=over, progress=False)
    run = layout.run_path(tmp_path, "PPO", 0)
    arrays = read_policy(run / layout.POLICY_FILE)
    assert arrays["w0"].shape[0] == 4 and arrays["obs_mean"].shape == (4,)
    assert 0.0 <= float(arrays["obs_mean"][3]) < 1.0  # the clock's running mean
    env = UnstableCSTREnv(observe_time=True)
    obs, _ = env.reset(seed=0)
    assert exotherm.load_policy(run)(obs).shape == (1,)
