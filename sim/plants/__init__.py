"""Procedural plants: pure functions of (PlantConfig, numpy Generator) returning a PlantSpec."""
