"""Front end: cell detection in comb images, registration into the spatial map, the sensors, ``beefilter map``."""
