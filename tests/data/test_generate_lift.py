"""Scripted robosuite Lift demos: Robomimic HDF5 that replays, converted into a store."""

import json

import h5py
import numpy as np
import pytest

pytest.importorskip("robosuite")

from dmzoo.data.generate.robosuite_lift import ENV_KWARGS, ENV_NAME, generate_lift  # noqa: E402


def test_scripted_lift_demo_succeeds_replays_and_converts(tmp_path):
    import robosuite

    store = generate_lift(tmp_path / "lift.zarr", episodes=1, seed=3, progress=False)
    # Measured: the scripted controller lifts the cube in about 50 steps.
    assert store.card["success_rate"] == 1.0 and store.num_steps < 120
    assert store.card["episodes"] == 1 and store.card["return_mean"] == 1.0
    assert store.shapes()["obs"] == ((19,), "float32")
    with h5py.File(tmp_path / "lift.hdf5", "r") as f:
        assert json.loads(f["data"].attrs["env_args"])["env_name"] == ENV_NAME
        demo = f["data/demo_0"]
        states, eef = demo["states"][:], demo["obs/robot0_eef_pos"][:]
        xml = demo.attrs["model_file"]
        assert demo.attrs["num_samples"] == len(states) == store.num_steps
        assert [n.decode() for n in f["mask/valid"][:]] == ["demo_0"]
    # Replaying a recorded state in a fresh env reproduces the recorded end-effector position (to
    # under a millimetre; measured difference 0.3 mm).
    env = robosuite.make(ENV_NAME, **ENV_KWARGS)
    env.reset()
    env.reset_from_xml_string(xml)
    k = len(states) // 2
    env.sim.set_state_from_flattened(states[k])
    env.sim.forward()
    np.testing.assert_allclose(env._get_observations(force_update=True)["robot0_eef_pos"], eef[k], atol=1e-3)
    env.close()
