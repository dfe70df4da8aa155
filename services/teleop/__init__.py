"""teleop: keyboard client; key mapping in keys.py, recording in recorder.py."""
