"""What a part is judged by: methods, recipes and parameters, registration, decision, grading."""
