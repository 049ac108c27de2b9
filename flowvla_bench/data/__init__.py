"""Demonstration datasets: collection, LIBERO-layout HDF5, optical flow and flow maps."""
