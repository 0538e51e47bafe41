"""The report: tables and figures from every fold's evaluation."""
