"""Flight software: divert guidance and the vehicle controller (casadi, numpy)."""
