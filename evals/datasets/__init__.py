"""Transition datasets: the Word2World format, the builder, planning task sets."""
