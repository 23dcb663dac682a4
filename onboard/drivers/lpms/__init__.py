"""lpms"""
