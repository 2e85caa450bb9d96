"""Curated datasets: one schema (`schema`), the writer (`export`) and the reader (`reader`)."""
