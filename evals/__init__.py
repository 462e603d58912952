"""Environments, transition datasets, metrics and evaluation runners."""
