"""tagvio.cli."""
