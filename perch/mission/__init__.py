"""The high-level controller: modes, commands, landing, target loss, limits."""
