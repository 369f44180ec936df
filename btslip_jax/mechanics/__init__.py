"""The walker: body, legs, muscles, hip controllers, and the Model that bundles them."""
