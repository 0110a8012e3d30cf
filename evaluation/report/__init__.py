"""The generalization report (``dicc report``): plan, domains, scoring, sections, rendering."""
