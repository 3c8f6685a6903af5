"""A compact RVT-style visual policy: virtual orthographic views of the camera cloud, heatmaps."""
