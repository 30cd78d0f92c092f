"""tagvio.estimator."""
