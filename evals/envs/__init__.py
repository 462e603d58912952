"""Text environments behind one typed interface, registered by name."""
