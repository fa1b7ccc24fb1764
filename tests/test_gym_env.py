"""The Gymnasium environment, its vector version and the Safety-Gymnasium wrapper."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import exotherm  # noqa: F401  (registers the environment)
from exotherm.envs.cstr_env import UnstableCSTREnv
from exotherm.envs.vector_env import CSTRVectorEnv
from exotherm.envs.wrappers import SafetyGymnasiumWrapper

ENV_ID = "exotherm/UnstableCSTR-v0"


def test_registered_and_passes_check_env():
    env = gym.make(ENV_ID)
    assert env.spec.max_episode_steps is None and env.unwrapped.task.horizon == 300  # the horizon ends episodes
    check_env(env.unwrapped, skip_render_check=True)
    check_env(UnstableCSTREnv(observe_previous_action=False), skip_render_check=True)


def test_make_overrides_reach_model_and_task():
    env = gym.make(ENV_ID, mode="eval", obs_noise_std=(0.0, 0.0), disturbance_magnitude=10.0, dt=0.1,
                   integrator="paper", soft_limit=380.0, hard_limit=390.0, termination_penalty=5.0, UA=4e4)
    u = env.unwrapped
    assert u.task.mode == "eval" and u.task.obs_noise_std == (0.0, 0.0) and u.task.dt == 0.1
    assert u.task.disturbance_magnitude == 10.0 and u.task.integrator == "paper"
    assert (u.task.soft_limit, u.task.hard_limit, u.task.termination_penalty) == (380.0, 390.0, 5.0)
    assert u.params.UA == 4e4


@pytest.mark.parametrize("kwargs,field", [({"dt": 0.0}, "dt"), ({"horizon": 0}, "horizon"),
                                          ({"soft_limit": 400.0}, "soft_limit"), ({"Tc_min": 380.0}, "Tc_min"),
                                          ({"obs_noise_std": (0.1, -0.1)}, "obs_noise_std"),
                                          ({"init_CA_range": (0.9, 0.1)}, "init_CA_range"),
                                          ({"bogus_field": 1}, "bogus_field")])
def test_make_rejects_invalid_config(kwargs, field):
    with pytest.raises(ValueError, match=field):
        gym.make(ENV_ID, **kwargs)


def test_step_info_and_obs():
    env = gym.make(ENV_ID)
    obs, info = env.reset(seed=3)
    assert obs.shape == (3,) and obs.dtype == np.float32 and obs[2] == 0.0
    obs, r, term, trunc, info = env.step(np.array([0.1], dtype=np.float32))
    for key in ("cost", "state", "coolant_temperature", "violation", "hard_violation", "diverged",
                "disturbance_step"):
        assert key in info
    assert info["state"].shape == (2,) and 40 <= info["disturbance_step"] <= 60
    assert obs[2] == pytest.approx(0.1)
    assert isinstance(r, float) and isinstance(term, bool) and isinstance(trunc, bool)


def test_same_seed_same_episode_bit_for_bit():
    def run(seed):
        env = gym.make(ENV_ID)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        rng = np.random.default_rng(0)
        for _ in range(100):
            obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 1))
            out.append(np.concatenate([obs, [r, info["cost"]], info["state"]]))
            if term or trunc:
                break
        return out

    a, b, c = run(7), run(7), run(8)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0])


def test_reset_options_pin_the_scenario():
    env = gym.make(ENV_ID, obs_noise_std=(0.0, 0.0))
    obs, info = env.reset(seed=0, options={"initial_state": (0.4, 355.0), "disturbance_step": 3})
    assert obs[0] == pytest.approx(0.4) and obs[1] == pytest.approx(355.0)
    assert info["disturbance_step"] == 3
    Ts = []
    for _ in range(4):
        _, _, _, _, info = env.step([0.0])
        Ts.append(info["state"][1])
    # the +20 K jump shows at step index 3
    assert Ts[3] - Ts[2] > 15.0
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"initial": (0.4, 355.0)})
    with pytest.raises(ValueError, match="disturbance_step"):
        env.reset(options={"disturbance_step": -1})
    with pytest.raises(ValueError, match="initial_state"):
        env.reset(options={"initial_state": (np.nan, 355.0)})


@pytest.mark.parametrize("bad", [[np.nan], [np.inf], [-np.inf]])
def test_nonfinite_action_raises(bad):
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array(bad))


def test_wrong_action_shape_raises_and_out_of_range_is_clipped():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2))
    _, _, _, _, info = env.step(np.array([5.0]))
    assert info["coolant_temperature"] == 380.0


def test_train_mode_terminates_eval_runs_full_horizon():
    # full heating from a hot start ignites the reactor
    env = gym.make(ENV_ID, mode="train")
    env.reset(seed=0, options={"initial_state": (0.9, 365.0)})
    for n in range(1, 301):
        _, _, term, trunc, info = env.step([1.0])
        if term or trunc:
            break
    assert term and info["hard_violation"] and not info["diverged"] and n < 300
    env = gym.make(ENV_ID, mode="eval")
    env.reset(seed=0, options={"initial_state": (0.9, 365.0)})
    for n in range(1, 400):
        _, _, term, trunc, info = env.step([1.0])
        assert not term
        assert np.all(np.isfinite(info["state"]))
        if trunc:
            break
    assert n == 300


def test_safety_gymnasium_wrapper_six_tuple():
    env = SafetyGymnasiumWrapper(gym.make(ENV_ID))
    env.reset(seed=0)
    out = env.step([0.0])
    assert len(out) == 6
    obs, r, c, term, trunc, info = out
    assert c == info["cost"]


def test_vector_env_matches_single_env_on_pinned_scenarios():
    n = 4
    x0 = np.array([[0.6, 345.0], [0.8, 355.0], [1.0, 365.0], [0.7, 350.0]])
    venv = CSTRVectorEnv(n, mode="eval", obs_noise_std=(0.0, 0.0))
    obs, _ = venv.reset(seed=0, options={"initial_state": x0, "disturbance_step": 5})
    actions = np.linspace(-0.8, 0.2, n)[:, None]
    singles = [UnstableCSTREnv(mode="eval", obs_noise_std=(0.0, 0.0)) for _ in range(n)]
    for i, e in enumerate(singles):
        e.reset(seed=0, options={"initial_state": tuple(x0[i]), "disturbance_step": 5})
    for _ in range(8):
        obs, r, term, trunc, info = venv.step(actions)
        for i, e in enumerate(singles):
            o1, r1, t1, tr1, i1 = e.step(actions[i])
            np.testing.assert_allclose(obs[i], o1, rtol=1e-6)
            assert r[i] == pytest.approx(r1, rel=1e-9) and info["cost"][i] == pytest.approx(i1["cost"])
            np.testing.assert_allclose(info["state"][i], i1["state"], rtol=1e-9)


def test_vector_env_next_step_autoreset():
    venv = CSTRVectorEnv(3, horizon=5, mode="eval")
    venv.reset(seed=1)
    for _ in range(5):
        obs, r, term, trunc, info = venv.step(np.zeros((3, 1)))
    assert trunc.all() and not term.any()
    # next step resets: reward 0, cost 0, not done, t restarts
    obs, r, term, trunc, info = venv.step(np.ones((3, 1)))
    assert np.all(r == 0.0) and np.all(info["cost"] == 0.0) and not (term.any() or trunc.any())
    assert np.all(obs[:, 2] == 0.0)  # a_{t-1} of a fresh episode
    obs, r, term, trunc, info = venv.step(np.ones((3, 1)))
    assert np.all(r != 0.0)


def test_vector_env_seeding_and_bad_input():
    a = CSTRVectorEnv(16).reset(seed=5)[0]
    b = CSTRVectorEnv(16).reset(seed=5)[0]
    assert np.array_equal(a, b)
    venv = CSTRVectorEnv(2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        venv.step(np.array([[0.0], [np.nan]]))
    with pytest.raises(ValueError, match="num_envs"):
        CSTRVectorEnv(0)
    with pytest.raises(ValueError, match="dt"):
        CSTRVectorEnv(2, dt=-1.0)
