"""Tests of tagvio.sim."""
