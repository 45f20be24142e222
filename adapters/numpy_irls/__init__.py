"""rbench's own back-end: vectorized NumPy/SciPy Gauss-Newton / LM with robust kernels and GNC (entry point: ``adapters.numpy_irls.adapter:NumpyAdapter``)."""
