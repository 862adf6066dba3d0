"""Test oracles: independent forms of the mechanics that the tests check the package against."""
