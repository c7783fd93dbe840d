"""The shared vocabulary under every layer: errors, units and quantities, the
YAML loader whose errors name file, line and field, name rules, clocks,
atomic files and disk room. It imports nothing of the project's own but
itself (docs/architecture.md)."""
