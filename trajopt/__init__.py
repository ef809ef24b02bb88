"""trajopt: the CasADi trajectory optimizer that cleans motions."""
