"""Robust MVD Baseline network and classical plane-sweep model."""
