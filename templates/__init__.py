"""Jinja2 templates of the generated C (shipped in the wheel as the package ``codegen.templates``)."""
