"""Pipeline stages; each module exposes run(cfg) -> Path of what it wrote."""
