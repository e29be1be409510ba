"""Dataset readers and writers, calibration files."""
