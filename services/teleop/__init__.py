"""teleop: keyboard client; key mapping in keys.py, recording in demonstration_recorder.py."""
