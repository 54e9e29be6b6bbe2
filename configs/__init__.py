"""Presets of rcpo-jax (JSON files, one per env/cost setting); installed as the package data
``rcpo_jax.configs`` (see pyproject.toml), read by ``rcpo_jax.core.presets``."""
