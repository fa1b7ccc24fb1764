"""The environments' edges (issue 13): real clients, the horizon, reset options, bad actions, NaN."""

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import exotherm  # noqa: F401  (registers the environment)
from exotherm.envs.cstr_env import UnstableCSTREnv
from exotherm.envs.jax_env import CSTRJaxEnv, EnvParams
from exotherm.envs.vector_env import CSTRVectorEnv
from exotherm.model.params import CSTRParams
from exotherm.task import core
from exotherm.task.config import TaskConfig

ENV_ID = "exotherm/UnstableCSTR-v0"


# -- item 1: Stable-Baselines3 (and any client that passes render_mode="rgb_array") ----------------------------

def test_sb3_make_vec_env_and_ppo_steps():
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(ENV_ID, n_envs=4, seed=0, env_kwargs={"horizon": 20})
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu")
    env = gym.make(ENV_ID, horizon=20)
    assert model.observation_space == env.observation_space and model.action_space == env.action_space
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=128)
    # two rollouts of n_steps x n_envs = 64 steps, each followed by one epoch (n_epochs = 1)
    assert model.num_timesteps == 128 and model._n_updates == 2
    # the gradient steps moved every parameter tensor (actor, critic, log-std)
    assert all(not np.array_equal(a.numpy(), b.detach().numpy()) for a, b in zip(before, model.policy.parameters(),
                                                                                 strict=True))
    # Monitor's episodes: at most the horizon long (train mode also ends at T_hard), every reward < 0
    eps = list(model.ep_info_buffer)
    assert len(eps) >= 4 and all(1 <= e["l"] <= 20 and np.isfinite(e["r"]) and e["r"] < 0 for e in eps), eps
    frames = venv.get_images()
    assert len(frames) == 4 and all(f.shape == (96, 160, 3) and f.dtype == np.uint8 for f in frames)


def test_render_rgb_array_and_unsupported_mode():
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for _ in range(10):
        env.step(np.array([1.0], dtype=np.float32))
    img = env.render()
    assert img.shape == (96, 160, 3) and img.dtype == np.uint8 and not np.array_equal(img, first)
    plain = gym.make(ENV_ID)
    plain.reset(seed=0)
    assert plain.render() is None
    with pytest.raises(ValueError, match="render_mode 'human'"):
        UnstableCSTREnv(render_mode="human")


# -- item 2: the task's horizon rules ------------------------------------------------------------------------

@pytest.mark.parametrize("horizon", [500, 120])
def test_task_horizon_sets_the_episode_length(horizon):
    env = gym.make(ENV_ID, mode="eval", horizon=horizon)
    env.reset(seed=0)
    n, trunc = 0, False
    while not trunc:
        _, _, term, trunc, _ = env.step(np.array([0.0]))
        n += 1
        assert not term and n <= horizon
    assert n == horizon


def test_registration_has_no_time_limit_and_vector_mismatch_is_an_error():
    assert gym.spec(ENV_ID).max_episode_steps is None
    with pytest.raises(ValueError, match="max_episode_steps=300 differs from the task's horizon=500"):
        gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", horizon=500, max_episode_steps=300)
    CSTRVectorEnv(2, horizon=200, max_episode_steps=200)


def test_vector_entry_point():
    venv = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", horizon=7, mode="eval")
    assert isinstance(venv.unwrapped, CSTRVectorEnv) and venv.num_envs == 3 and venv.unwrapped.task.horizon == 7
    venv.reset(seed=0)
    for _ in range(7):
        *_, trunc, _ = venv.step(np.zeros((3, 1)))
    assert trunc.all()


# -- item 7: one initial_state rule for both envs --------------------------------------------------------------

BAD_X0 = [(0.5, -350.0), (-0.5, 350.0), (0.5, 5000.0), (np.nan, 350.0), (0.5, np.inf), (3.0, 350.0)]


@pytest.mark.parametrize("x0", BAD_X0)
def test_initial_state_rejected_by_both_envs(x0):
    with pytest.raises(ValueError, match="initial_state"):
        UnstableCSTREnv().reset(seed=0, options={"initial_state": x0})
    with pytest.raises(ValueError, match="initial_state"):
        CSTRVectorEnv(2).reset(seed=0, options={"initial_state": x0})
    with pytest.raises(ValueError, match="initial_state"):
        CSTRVectorEnv(2).reset(seed=0, options={"initial_state": [[0.5, 350.0], list(x0)]})


def test_issue_vector_initial_state_is_rejected():
    with pytest.raises(ValueError, match=r"initial_state .*\[0\.5, -350\.0\]"):
        CSTRVectorEnv(2).reset(options={"initial_state": [[0.5, -350], [-0.5, 350]]})


@pytest.mark.parametrize("opts,match", [
    ({"initial_state": (0.5,)}, "initial_state must have shape"),
    ({"initial_state": None}, "initial_state is None"),
    ({"initial_state": ("a", "b")}, "initial_state must be numbers"),
    ({"disturbance_step": None}, "disturbance_step is None"),
    ({"disturbance_step": 10**12}, "disturbance_step must be in"),
    ({"disturbance_step": 1e12}, "disturbance_step must be an integer"),
    ({"disturbance_step": True}, "disturbance_step must be an integer"),
    ({"disturbance_step": -1}, "disturbance_step must be in"),
])
def test_reset_option_errors_are_one_line_value_errors(opts, match):
    for env in (UnstableCSTREnv(), CSTRVectorEnv(2)):
        with pytest.raises(ValueError, match=match) as e:
            env.reset(seed=0, options=opts)
        assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="options must be a dict"):
        UnstableCSTREnv().reset(options=[("initial_state", (0.5, 350.0))])


def test_valid_reset_options_still_pin_the_scenario():
    venv = CSTRVectorEnv(2, obs_noise_std=(0.0, 0.0))
    obs, info = venv.reset(seed=0, options={"initial_state": [[0.5, 350.0], [0.0, 300.0]],
                                            "disturbance_step": np.array([3, 4], dtype=np.int64)})
    np.testing.assert_allclose(obs[:, :2], [[0.5, 350.0], [0.0, 300.0]])
    assert info["disturbance_step"].tolist() == [3, 4]
    _, info = UnstableCSTREnv().reset(seed=0, options={"initial_state": np.array([0.5, 350.0], np.float32),
                                                       "disturbance_step": np.int64(5)})
    assert info["disturbance_step"] == 5


# -- item 8: NaN / inf actions: no NaN leaves any env ---------------------------------------------------------

@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_action_numpy_and_gymnasium_raise(bad):
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be finite"):
        env.step(np.array([bad]))
    venv = CSTRVectorEnv(3)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="action must be finite"):
        venv.step(np.array([[0.0], [bad], [0.0]]))


@pytest.mark.parametrize("mode", ["train", "eval"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_action_jax_ends_episode_with_finite_numbers(bad, mode):
    env = CSTRJaxEnv()
    params = EnvParams(task=TaskConfig(mode=mode))
    step = jax.jit(env.step, static_argnums=3)
    _, state = env.reset(jax.random.PRNGKey(0), params)
    _, state, *_ = step(jax.random.PRNGKey(1), state, jnp.array([0.3]), params)
    obs, nxt, r, c, term, trunc, info = step(jax.random.PRNGKey(2), state, jnp.array([bad]), params)
    assert bool(term) and bool(info["invalid_action"]) and not bool(trunc)
    for x in jax.tree_util.tree_leaves((obs, nxt, r, c, info)):
        assert np.all(np.isfinite(np.asarray(x, dtype=np.float64)))
    assert float(info["final_obs"][2]) == pytest.approx(0.3)  # the previous action is held


def test_nonfinite_action_core_rule_numpy_batch():
    task, p = TaskConfig(), CSTRParams()
    s = core.CSTRState(ca=np.full(3, 0.5), T=np.full(3, 350.0), prev_action=np.full(3, 0.2),
                       t=np.ones(3, np.int32), disturbance_step=np.full(3, 50, np.int32))
    from exotherm.envs.cstr_env import numpy_integrator

    nxt, r, c, term, trunc, info = core.transition(s, np.array([np.nan, 0.5, -np.inf]), numpy_integrator(p, task),
                                                   p, task, np)
    assert term.tolist() == [True, False, True] and info["invalid_action"].tolist() == [True, False, True]
    assert all(np.all(np.isfinite(x)) for x in (*nxt, r, c, info["coolant_temperature"]))


# -- rough edges ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("bad", ["0.5", ["0.5"], True, np.array([True]), [[0.1]], 0.5, np.array([1 + 2j]),
                                 [0.1, 0.2], [[0.1], [0.2, 0.3]]])
def test_gymnasium_env_rejects_what_box_rejects(bad):
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)


def test_vector_env_rejects_wrong_action_shape():
    venv = CSTRVectorEnv(2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros(2))


@pytest.mark.parametrize("kwargs", [{"dt": np.float32(0.05)}, {"horizon": np.int64(50)}, {"UA": np.float64(4e4)},
                                    {"setpoint_T": np.int64(360)}, {"obs_noise_std": np.array([0.0, 0.1])},
                                    {"train_disturbance_steps": (np.int64(10), np.int32(20))},
                                    {"observe_previous_action": np.bool_(False)}])
def test_numpy_scalars_are_accepted_as_config_values(kwargs):
    env = UnstableCSTREnv(**kwargs)
    (name, v), = kwargs.items()
    got = getattr(env.task, name) if hasattr(env.task, name) else getattr(env.params, name)
    assert not isinstance(got, np.generic) and not any(isinstance(x, np.generic) for x in np.atleast_1d(got).tolist())
    env.reset(seed=0)
    env.step(np.array([0.0]))
    hash(env.task), hash(env.params)


@pytest.mark.parametrize("kwargs,field", [({"horizon": np.float64(50.0)}, "horizon"), ({"dt": np.bool_(True)}, "dt"),
                                          ({"UA": np.bool_(True)}, "UA")])
def test_numpy_non_numbers_still_rejected(kwargs, field):
    with pytest.raises(ValueError, match=field):
        UnstableCSTREnv(**kwargs)


def test_paper_integrator_unphysical_states_are_divergence():
    venv = CSTRVectorEnv(500, integrator="paper", mode="eval")
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    p, diverged = venv.params, 0
    for _ in range(150):
        obs, r, term, trunc, info = venv.step(rng.uniform(-1, 1, (500, 1)))
        ca, T = info["state"][:, 0], info["state"][:, 1]
        assert ca.min() >= -core.CA_TOL * p.C_Af and T.min() >= min(p.T_f, p.Tc_min) - core.T_TOL
        assert np.all(term[info["diverged"]]) and np.all(np.isfinite(r))
        assert np.all(venv.single_observation_space.low <= obs.min(axis=0))
        diverged += int(info["diverged"].sum())
    assert diverged > 0


def test_reachable_region_flags_negative_ca_and_cold_T():
    p, task = CSTRParams(), TaskConfig()
    s = core.CSTRState(ca=np.float64(0.5), T=np.float64(350.0), prev_action=np.float64(0.0), t=np.int32(1),
                       disturbance_step=np.int32(50))
    for bad in (lambda ca, T, Tc: (-0.05, T), lambda ca, T, Tc: (ca, 26.0), lambda ca, T, Tc: (1.2, T)):
        nxt, r, c, term, _, info = core.transition(s, np.float64(0.0), bad, p, task, np)
        assert info["diverged"] and term and nxt.ca == 0.5 and nxt.T == 350.0
    ok = core.transition(s, np.float64(-1.0), lambda ca, T, Tc: (0.0, 240.0), p, task, np)  # T_c = 240 K
    assert not ok[5]["diverged"]
