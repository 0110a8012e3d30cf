"""Speed and memory measurement (``dicc bench``) and its tables."""
