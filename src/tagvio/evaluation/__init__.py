"""tagvio.evaluation."""
