"""The flexibility envelope on the DSO's grid: exact constant-power bands and the messages."""
