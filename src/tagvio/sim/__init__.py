"""tagvio.sim."""
