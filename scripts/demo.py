"""The demo: grows as the product does (see README)."""
print("EcoFlight Companion demo: nothing to show yet.")
