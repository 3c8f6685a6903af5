"""Work-labelled datasets: collection, keyframes, the on-disk format, HDBSCAN filtering."""
