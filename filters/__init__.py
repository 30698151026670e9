"""Real-time filters replayed from raw data: the seed paper's EKF (`ahrsref.filters.ekf`)
and tuning sweeps over it (`ahrsref.filters.tune`)."""
