"""Stereo datasets behind one API (installed as ``dicc.datasets``)."""
