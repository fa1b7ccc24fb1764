"""``envs.jump_flag.JumpFlagEnv``: the jump detector's flag as the JAX env's last observation entry,
equal step by step to the detector a deployed policy runs (``exotherm.task.jump`` on NumPy), reset with
the episode; and on-policy training with ``algo_cfgs.observe_jump`` writes a policy that runs it."""

import jax
import numpy as np
import pytest

from exotherm.envs.jax_env import CSTRJaxEnv, EnvParams
from exotherm.envs.jump_flag import JumpFlagEnv
from exotherm.model import integrators
from exotherm.model.params import CSTRParams
from exotherm.task import jump
from exotherm.task.config import TaskConfig

TASK = TaskConfig(mode="eval", horizon=100)  # the jump (steps 60-80) comes in the episode
PARAMS = EnvParams(model=CSTRParams(), task=TASK)
K = 66  # the disturbance step of the pinned scenario




def _pi(T):  # a cooling-biased P controller keeps the reactor below T_hard through the jump
    return float(np.clip(-0.08 * (T - 345.0), -1.0, 1.0))


def test_flag_equals_the_numpy_detector_and_catches_the_jump():
    env = JumpFlagEnv(CSTRJaxEnv())
    assert env.obs_dim(PARAMS) == TASK.obs_dim + 1
    integrate = integrators.make(TASK.integrator_spec, CSTRParams(), TASK.dt, "numpy")
    det = jump.init(np)
    step = jax.jit(env.step, static_argnums=3)
    keys = jax.random.split(jax.random.PRNGKey(3), TASK.horizon + 1)
    obs, state = env.reset_to(keys[0], PARAMS, 0.8, 350.0, K)
    flags = []
    for i in range(TASK.horizon - 1):
        obs = np.asarray(obs)
        f = jump.flag(det, float(obs[1]), TASK)
        assert obs[-1] == float(f), f"step {i}: env flag {obs[-1]}, detector {f}"
        flags.append(bool(f))
        a = _pi(float(obs[1]))
        det = jump.advance(det, f, float(obs[0]), float(obs[1]), a, integrate, CSTRParams(), TASK)
        obs, state, *_ = step(keys[i + 1], state, np.array([a]), PARAMS)
    first = flags.index(True)
    assert first == K + 1  # the measurement after the jump's step, not the window's end (81)
    assert all(flags[first:])  # latched


def test_final_obs_has_the_flag_and_the_detector_restarts_with_the_episode():
    task = TASK.replace(horizon=90)
    params = EnvParams(model=CSTRParams(), task=task)
    env = JumpFlagEnv()
    step = jax.jit(env.step, static_argnums=3)
    keys = jax.random.split(jax.random.PRNGKey(5), 92)
    obs, state = env.reset_to(keys[0], params, 0.8, 350.0, K)
    for i in range(90):
        obs, state, _, _, term, trunc, info = step(keys[i + 1], state, np.array([_pi(float(obs[1]))]), params)
        if bool(term | trunc):
            break
    assert bool(trunc) and i == 89
    assert float(info["final_obs"][-1]) == 1.0  # the jump came at K and was seen
    assert float(obs[-1]) == 0.0 and int(state.det.t) == 0 and not bool(state.flag)  # a fresh episode
    assert np.array_equal(np.asarray(state.meas), np.asarray(obs[:2]))


@pytest.mark.slow  # ~30 s: the engine's compilation
def test_ppo_trains_with_the_flag_and_its_policy_runs_the_detector(tmp_path):
    """The engine's input and normaliser gain the flag; the policy file runs the detector in NumPy and JAX alike."""
    from exotherm.evaluation import controllers, protocol
    from exotherm.evaluation.scenarios import eval_task, make_scenarios
    from exotherm.experiments.train import train
    from exotherm.rundir import layout
    from exotherm.rundir.policy_file import load_jax_policy, load_policy, read_policy

    over = {"algo_cfgs.steps_per_epoch": 300, "algo_cfgs.update_iters": 2, "logger_cfgs.use_tensorboard": False,
            "algo_cfgs.observe_jump": True}
    (run,) = train("PPO", seeds=[0], out=tmp_path, total_steps=600, overrides=over, progress=False)
    arrays = read_policy(run / layout.POLICY_FILE)
    assert bool(arrays["jump_detector"]) and arrays["w0"].shape[0] == 4 and arrays["obs_mean"].shape == (4,)
    assert 0.0 <= float(arrays["obs_mean"][3]) < 1.0  # the flag's running mean
    info = layout.read_run(run)
    assert info.config["algo_cfgs"]["observe_jump"] is True
    task = eval_task(info.task, 100)
    scen = make_scenarios(1234, 3, task)
    pol = load_jax_policy(run)
    r_np = protocol.rollout(controllers.from_numpy_policy("PPO", load_policy(run)), scen, info.model, task)
    r_jx = protocol.rollout(controllers.JaxController("PPO", pol.step, pol.params, pol.carry0), scen, info.model, task)
    np.testing.assert_allclose(r_np["T"], r_jx["T"], atol=0.05)  # float64 NumPy plant vs float32 JAX
