"""Camera backends behind :func:`microvis_rs.io.open_camera`; each imports its driver lazily."""
