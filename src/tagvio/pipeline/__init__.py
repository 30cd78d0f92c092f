"""tagvio.pipeline."""
