"""tagvio.mapping."""
