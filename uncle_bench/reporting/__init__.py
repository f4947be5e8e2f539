"""Reporting: tables and text from the results database."""
