"""Built-in plugins of uncle-bench, registered through the entry-point group ``uncle_bench``."""
