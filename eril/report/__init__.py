"""Tables (Markdown, LaTeX) and plots of results."""
