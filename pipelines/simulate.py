"""A simulated run with the seed paper's EKF replayed on it (``ahrsref simulate``).

`ahrsref.datasets.simulate.simulate` makes the sensor data and the truth;
here the EKF (`ahrsref.filters.ekf.replay`, default parameters unless given)
is replayed on them with the true magnetometer calibration (the onboard
filter is taken as calibrated) and added as ``attitude/ekf``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ahrsref.calibration.model import Calibration
from ahrsref.datasets.run import Run
from ahrsref.datasets.sensor_model import SensorModel
from ahrsref.datasets.simulate import Simulation, simulate
from ahrsref.filters.ekf import ReplayResult, replay
from ahrsref.filters.params import EkfParams

EKF_NOTE = ("ahrsref.filters.ekf replayed on these data with its default parameters and the true magnetometer "
            "calibration (the onboard filter is taken as calibrated)")


@dataclass
class SimulatedRun:
    """The simulation (sensor data and truth) and the EKF replayed on it (its ``attitude/ekf``)."""

    simulation: Simulation
    ekf: ReplayResult

    @property
    def run(self) -> Run:
        return self.simulation.run


def true_calibration(sim: Simulation) -> Calibration:
    """The simulated sensor's true magnetometer calibration (hard iron and the inverse distortion)."""
    truth = sim.run.meta["simulation"]
    return Calibration(hard_iron_ut=np.asarray(truth["hard_iron_uT"], dtype=np.float64),
                       soft_iron=np.asarray(truth["soft_iron"], dtype=np.float64))


def simulate_run(profile: str, seed: int = 0, duration_s: float | None = None, condition: str = "I",
                 sensor: SensorModel | None = None, ekf_params: EkfParams | None = None) -> SimulatedRun:
    """Simulate ``profile`` and replay the EKF on it (its table ``attitude/ekf``)."""
    sim = simulate(profile, seed=seed, duration_s=duration_s, condition=condition, sensor=sensor)
    res = replay(sim.run, ekf_params, true_calibration(sim))
    sim.run.attitude["ekf"] = res.table()
    sim.run.meta["simulation"]["ekf"] = EKF_NOTE
    return SimulatedRun(simulation=sim, ekf=res)
