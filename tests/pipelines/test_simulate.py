"""simulate_run: the simulator's sensor data plus the EKF replayed on them, the same for a seed."""

from __future__ import annotations

import numpy as np

from ahrsref.datasets.simulate import SensorModel, simulate
from ahrsref.geometry import quat_conjugate, quat_multiply, quat_to_rotvec
from ahrsref.pipelines import simulate_run


def test_sensor_data_only_in_the_simulator_and_the_ekf_added_on_top():
    sim = simulate("fms", seed=12, duration_s=60.0)
    both = simulate_run("fms", seed=12, duration_s=60.0)
    assert set(sim.run.attitude) == {"truth"}
    assert set(both.run.attitude) == {"truth", "ekf"}
    assert both.run.imu.equals(sim.run.imu) and both.run.mag.equals(sim.run.mag)
    q_e = both.run.attitude["ekf"][["qw", "qx", "qy", "qz"]].to_numpy()
    q_t = both.run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
    err_deg = np.degrees(np.linalg.norm(quat_to_rotvec(quat_multiply(q_e, quat_conjugate(q_t))), axis=1))
    late = both.run.t_s > 30.0
    assert np.sqrt(np.mean(err_deg[late] ** 2)) < 2.0  # the seed paper's filter, converged


def test_each_random_stream_is_its_own():
    """A change to one noise source leaves every other stream's draws as they were."""
    base = simulate("static", seed=3, duration_s=30.0)
    louder_mag = simulate("static", seed=3, duration_s=30.0, sensor=SensorModel(mag_noise_ut_rthz=0.5))
    assert louder_mag.run.imu.equals(base.run.imu)
    assert not louder_mag.run.mag.equals(base.run.mag)
    np.testing.assert_array_equal(louder_mag.gyro_bias_rad_s, base.gyro_bias_rad_s)
    longer = simulate("static", seed=3, duration_s=40.0)  # more samples: the turn-on biases are the same
    np.testing.assert_array_equal(longer.gyro_bias_rad_s[0], base.gyro_bias_rad_s[0])
    np.testing.assert_array_equal(longer.accel_bias_m_s2, base.accel_bias_m_s2)


def test_deterministic_for_a_seed():
    a = simulate_run("fms", seed=4, duration_s=20).run
    b = simulate_run("fms", seed=4, duration_s=20).run
    c = simulate_run("fms", seed=5, duration_s=20).run
    assert a.imu.equals(b.imu) and a.mag.equals(b.mag) and a.attitude["ekf"].equals(b.attitude["ekf"])
    assert not a.imu.equals(c.imu)
