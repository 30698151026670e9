"""Real-time filters replayed from raw data: the seed paper's EKF (issue 6: not yet built)."""
