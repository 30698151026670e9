"""BROAD import: a tiny file written here (known truth) and real trials (skipped when absent)."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from ahrsref.cli import main
from ahrsref.datasets.broad import import_broad
from ahrsref.datasets.run import Run, read_run
from ahrsref.errors import InputError
from ahrsref.geometry import quat_from_euler_zyx, quat_rotate, quat_to_matrix

FS = 285.714


def rest_checks(run: Run, rest: np.ndarray) -> tuple[float, float]:
    """(tilt error of gravity [deg], azimuth of the horizontal field [deg]) at rest."""
    q = run.attitude["reference"][["qw", "qx", "qy", "qz"]].to_numpy()
    ok = rest & np.isfinite(q).all(axis=1)
    r_nb = quat_to_matrix(q[ok])
    f_n = np.einsum("nij,nj->ni", r_nb, run.f_b_m_s2[ok]).mean(axis=0)
    m_n = np.einsum("nij,nj->ni", r_nb, run.mag[["mx", "my", "mz"]].to_numpy()[ok]).mean(axis=0)
    tilt = np.degrees(np.arccos(-f_n[2] / np.linalg.norm(f_n)))  # specific force points up (-z NED)
    azimuth = np.degrees(np.arctan2(m_n[1], m_n[0]))
    return float(tilt), float(azimuth)


def write_tiny_broad(path: Path, n: int = 600) -> dict[str, np.ndarray]:
    """A BROAD-layout file: a sensor at rest in three known attitudes, ENU, y = magnetic north."""
    rng = np.random.default_rng(5)
    # attitude sensor -> ENU from ZYX angles in ENU (yaw about up)
    yaw = np.repeat([0.3, 1.9, -2.5], n // 3)
    pitch = np.repeat([0.1, -0.4, 0.2], n // 3)
    roll = np.repeat([-0.2, 0.5, 2.8], n // 3)
    q_enu_s = quat_from_euler_zyx(yaw, pitch, roll)
    r_enu_s = quat_to_matrix(q_enu_s)
    f_enu = np.array([0.0, 0.0, 9.81])  # specific force at rest points up
    dip = np.radians(65.0)
    m_enu = 48.0 * np.array([0.0, np.cos(dip), -np.sin(dip)])  # north and down
    acc = np.einsum("nji,j->ni", r_enu_s, f_enu) + rng.normal(0, 0.02, (n, 3))
    mag = np.einsum("nji,j->ni", r_enu_s, m_enu) + rng.normal(0, 0.3, (n, 3))
    gyr = rng.normal(0, 0.002, (n, 3))
    quat = q_enu_s.copy()
    quat[50:60] = np.nan
    movement = np.zeros(n, bool)
    movement[n // 3:] = True
    with h5py.File(path, "w") as f:
        for k, a in (("imu_gyr", gyr), ("imu_acc", acc), ("imu_mag", mag), ("opt_quat", quat),
                     ("movement", movement), ("opt_pos", np.zeros((n, 3)))):
            f.create_dataset(k, data=a, compression="gzip")
        f.attrs["sampling_rate"] = FS
        f.attrs["info"] = "tiny test trial"
    return {"movement": movement}


def test_tiny_broad_file(tmp_path: Path):
    src = tmp_path / "99_tiny.hdf5"
    truth = write_tiny_broad(src)
    assert main(["import", "broad", str(src), "--out", str(tmp_path / "run"), "-q"]) == 0
    run = read_run(tmp_path / "run")
    assert run.meta["body_frame"] == "sensor" and run.meta["nav_frame"] == "NED"
    np.testing.assert_allclose(np.diff(run.t_s), 1.0 / FS, rtol=1e-12)
    for seg in range(3):
        rest = np.zeros(len(run.imu), bool)
        rest[seg * 200:(seg + 1) * 200] = True
        tilt, azimuth = rest_checks(run, rest)
        assert tilt < 2.0
        assert abs(azimuth) < 5.0
    ref = run.attitude["reference"]
    assert ref.qw.isna().sum() == 10 and ref.qw[50:60].isna().all()
    assert run.scored["scored"].to_numpy().tolist() == truth["movement"].tolist()
    # the converted reference keeps the sensor's own axes: gravity in body = accelerometer
    q = ref[["qw", "qx", "qy", "qz"]].to_numpy()[0]
    g_b = quat_rotate(np.r_[q[0], -q[1:]], [0.0, 0.0, -9.81])
    assert np.degrees(np.arccos(g_b @ run.f_b_m_s2[0] / 9.81 / np.linalg.norm(run.f_b_m_s2[0]))) < 2.0


def test_broad_errors(tmp_path: Path, capsys):
    bad = tmp_path / "bad.hdf5"
    bad.write_bytes(b"this is not hdf5")
    with pytest.raises(InputError, match=r"bad.hdf5: not a readable HDF5 file"):
        import_broad(bad)
    good = tmp_path / "good.hdf5"
    write_tiny_broad(good)
    truncated = tmp_path / "trunc.hdf5"
    truncated.write_bytes(good.read_bytes()[:4000])
    assert main(["import", "broad", str(truncated), "--out", str(tmp_path / "out")]) == 2
    assert "trunc.hdf5: " in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    with h5py.File(good, "a") as f:
        del f["imu_mag"]
    with pytest.raises(InputError, match=r"good.hdf5: no dataset 'imu_mag'"):
        import_broad(good)


@pytest.mark.parametrize(("dataset", "value", "words"), [
    ("opt_quat", "scaled by 2", "row 0 has norm 2"),
    ("movement", "yes/no words", "'movement' holds"),
])
def test_broad_values_the_validation_table_refuses(tmp_path: Path, dataset: str, value: str, words: str):
    """opt_quat off unit norm is refused before the ENU -> NED conversion could normalise it; a
    movement mask of words is no mask (astype(bool) made every sample scored)."""
    src = tmp_path / "t.hdf5"
    write_tiny_broad(src)
    with h5py.File(src, "a") as f:
        data = f[dataset][()]
        del f[dataset]
        if dataset == "opt_quat":
            f.create_dataset(dataset, data=2.0 * data)
        else:
            f.create_dataset(dataset, data=np.where(data, "yes", "no").astype("S3"))
    with pytest.raises(InputError, match=words):
        import_broad(src)


def test_a_broad_rate_in_the_wrong_unit_is_refused(tmp_path: Path):
    src = tmp_path / "t.hdf5"
    write_tiny_broad(src)
    with h5py.File(src, "a") as f:
        f.attrs["sampling_rate"] = 1e12
    with pytest.raises(InputError, match="outside"):
        import_broad(src)


@pytest.mark.parametrize("trial", ["01_undisturbed_slow_rotation_A", "14_undisturbed_slow_translation_with_breaks_B"])
def test_real_broad_trial(broad_dir: Path, tmp_path: Path, trial: str):
    src = broad_dir / f"{trial}.hdf5"
    if not src.is_file():
        pytest.skip(f"{src} absent")
    assert main(["import", "broad", str(src), "--out", str(tmp_path / "run"), "-q"]) == 0
    run = read_run(tmp_path / "run")
    scored = run.scored["scored"].to_numpy()
    rest = np.zeros_like(scored)
    rest[: int(np.argmax(scored))] = True  # the initial rest before the movement phase
    assert rest.sum() > 20 * FS
    tilt, azimuth = rest_checks(run, rest)
    assert tilt < 2.0, tilt
    assert abs(azimuth) < 5.0, azimuth


def test_every_broad_trial_imports(broad_dir: Path):
    trials = sorted(broad_dir.glob("*.hdf5"))
    for src in trials:
        run = import_broad(src)  # warnings are errors under pytest: none expected
        ref = run.attitude["reference"]
        assert len(ref) == len(run.imu) == len(run.mag) == len(run.scored)
        assert run.scored["scored"].mean() > 0.3, src.name
        assert abs(run.sample_rate_hz - 285.714) < 0.01
