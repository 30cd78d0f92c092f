"""tagvio.frontend."""
