"""Keyframe policies: the interface the energy regulariser needs, and a CPU-trainable baseline."""
