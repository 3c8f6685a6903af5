"""The object-frame policy: key actions as poses in the frame of an attended object."""
