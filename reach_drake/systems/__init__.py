"""Drake systems: thin adapters (ports, state, events) around the pure layers."""
