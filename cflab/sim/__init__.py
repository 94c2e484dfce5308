"""Digital twin of the thesis bench: catheter mechanics, camera, sensor and actuators."""
