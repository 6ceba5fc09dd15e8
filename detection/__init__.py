"""Front end: open-cell detection in comb images (and, later, registration into the map)."""
