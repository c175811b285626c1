"""Plant kinds: one module each (see docs/extending.md); :mod:`.dispatch` calls them."""
