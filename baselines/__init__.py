"""Baseline methods behind one adapter interface."""
