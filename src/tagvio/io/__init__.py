"""tagvio.io."""
