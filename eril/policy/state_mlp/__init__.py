"""The state MLP: the first baseline (anchored position regression over the flat state)."""
