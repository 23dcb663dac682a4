"""vesc"""
