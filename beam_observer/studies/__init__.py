"""Offline studies on the core: exact error, decay atlas, gain design, noise, spillover."""
