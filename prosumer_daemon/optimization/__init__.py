"""The emission-aware OCP: blocks per asset, penalties, input mapping, MPC solve."""
