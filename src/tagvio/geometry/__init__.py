"""tagvio.geometry."""
