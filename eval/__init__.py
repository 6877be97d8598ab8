"""Evaluation harness for the Robust Multi-view Depth Benchmark."""
