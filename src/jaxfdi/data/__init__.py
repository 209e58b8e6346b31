"""Recordings of a real arm: ``Recording`` (commands, encoder readings, gripper, fault labels on a
uniform grid), loaded from CSV, NPZ, ROS 2 bags and MCAP files, padded into batches, and replayed
offline through a residual generator and the detector (``replay``), the detection thresholds
calibrated on fault-free recordings (``calibrate_on_recordings``). ``docs/recordings.md``
documents the formats."""

from jaxfdi.data.bags import is_bag_folder, load_bag
from jaxfdi.data.calibrate import calibrate_on_recordings, recording_peaks, window_peaks_of
from jaxfdi.data.files import csv_columns, load_recording, load_recordings, npz_columns, recording_paths
from jaxfdi.data.recording import GAP, JITTER, UNITS, Recording, from_columns, from_trajectory, pad_recordings, recording_columns, time_grid
from jaxfdi.data.replay import Replay, replay, replay_arrays, replay_one
