"""The `meshedup` command: inspect, convert, correct."""
