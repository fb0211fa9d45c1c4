//! The scene shader's control flow is never decided by uniform values alone.
//!
//! lavapipe (Mesa 22.3, the CI's Vulkan driver) inlines the uniform values that decide a branch or
//! the end of a loop, and compiles the shader again at every bind of its uniform block. A loop to a
//! uniform light count made every rendered step 33x slower on a cold Mesa shader cache (70 against
//! 2.1 CPU-ms, measured when the scene got its model lights), while a warm cache hid most of it. No render test can see that without
//! timing, so this reads the shader's control flow the way lavapipe does: an `if`, a `switch` or a
//! loop exit whose condition is computed from uniform loads and constants only (through locals,
//! such as a loop counter, and function arguments) is one lavapipe inlines. A condition that also
//! reads a varying or a storage buffer is not, nor is a `select`, which is data flow.

use std::collections::HashMap;

use naga::{AddressSpace, Block, Expression, Function, Handle, Module, Statement};

const SCENE_SHADER: &str = include_str!("../../src/shaders/scene.wgsl");

/// What a value is computed from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Source {
    /// Only from constants and uniform loads: known before the draw.
    fixed: bool,
    /// From at least one uniform load.
    uniform: bool,
}

impl Source {
    const CONSTANT: Source = Source {
        fixed: true,
        uniform: false,
    };
    const UNIFORM: Source = Source {
        fixed: true,
        uniform: true,
    };
    const VARYING: Source = Source {
        fixed: false,
        uniform: false,
    };

    fn and(self, other: Source) -> Source {
        Source {
            fixed: self.fixed && other.fixed,
            uniform: self.uniform || other.uniform,
        }
    }

    /// A condition lavapipe would inline.
    fn inlinable(self) -> bool {
        self.fixed && self.uniform
    }
}

/// The sources of one function's values, given those of its arguments.
struct Flow<'a> {
    module: &'a Module,
    function: &'a Function,
    name: String,
    arguments: Vec<Source>,
    /// Per local variable: all values stored in it together.
    locals: Vec<Source>,
    /// Per call's result expression: what the callee returns.
    call_results: HashMap<Handle<Expression>, Source>,
    memo: Vec<Option<Source>>,
    stores: Vec<Source>,
    returns: Source,
    problems: Vec<String>,
}

impl<'a> Flow<'a> {
    fn new(module: &'a Module, function: &'a Function, name: &str, arguments: Vec<Source>) -> Self {
        Flow {
            module,
            function,
            name: name.to_owned(),
            arguments,
            locals: vec![Source::CONSTANT; function.local_variables.len()],
            call_results: HashMap::new(),
            memo: vec![None; function.expressions.len()],
            stores: Vec::new(),
            returns: Source::CONSTANT,
            problems: Vec::new(),
        }
    }

    /// Walks the function until what its locals hold stops changing (a loop stores late).
    fn run(mut self) -> (Source, Vec<String>) {
        for _ in 0..100 {
            let before = (self.locals.clone(), self.call_results.clone());
            self.memo.iter_mut().for_each(|m| *m = None);
            self.problems.clear();
            self.returns = Source::CONSTANT;
            // What each local holds: its initializer (zero without one) and every store.
            self.stores = vec![Source::CONSTANT; self.locals.len()];
            let function = self.function;
            for (handle, local) in function.local_variables.iter() {
                if let Some(init) = local.init {
                    self.stores[handle.index()] = self.source(init);
                }
            }
            self.block(&function.body);
            self.locals = self.stores.clone();
            if (self.locals.clone(), self.call_results.clone()) == before {
                return (self.returns, self.problems);
            }
        }
        panic!("{}: the sources of the locals do not settle", self.name)
    }

    fn source(&mut self, handle: Handle<Expression>) -> Source {
        if let Some(known) = self.memo[handle.index()] {
            return known;
        }
        let all = |flow: &mut Self, handles: &[Handle<Expression>]| {
            handles
                .iter()
                .fold(Source::CONSTANT, |acc, &h| acc.and(flow.source(h)))
        };
        let function = self.function;
        let result = match &function.expressions[handle] {
            Expression::Literal(_)
            | Expression::Constant(_)
            | Expression::Override(_)
            | Expression::ZeroValue(_) => Source::CONSTANT,
            // A pointer: what loads through it read.
            Expression::GlobalVariable(global) => match self.module.global_variables[*global].space
            {
                AddressSpace::Uniform | AddressSpace::Immediate => Source::UNIFORM,
                _ => Source::VARYING,
            },
            Expression::LocalVariable(local) => self.locals[local.index()],
            Expression::FunctionArgument(index) => self.arguments[*index as usize],
            Expression::CallResult(_) => self
                .call_results
                .get(&handle)
                .copied()
                .unwrap_or(Source::CONSTANT),
            Expression::Compose { components, .. } => all(self, components),
            Expression::Access { base, index } => all(self, &[*base, *index]),
            Expression::AccessIndex { base, .. } => self.source(*base),
            Expression::Splat { value, .. } => self.source(*value),
            Expression::Swizzle { vector, .. } => self.source(*vector),
            Expression::Load { pointer } => self.source(*pointer),
            Expression::Unary { expr, .. }
            | Expression::Derivative { expr, .. }
            | Expression::As { expr, .. }
            | Expression::ArrayLength(expr) => self.source(*expr),
            Expression::Relational { argument, .. } => self.source(*argument),
            Expression::Binary { left, right, .. } => all(self, &[*left, *right]),
            Expression::Select {
                condition,
                accept,
                reject,
            } => all(self, &[*condition, *accept, *reject]),
            Expression::Math {
                arg,
                arg1,
                arg2,
                arg3,
                ..
            } => {
                let args: Vec<_> = [Some(*arg), *arg1, *arg2, *arg3]
                    .into_iter()
                    .flatten()
                    .collect();
                all(self, &args)
            }
            other => panic!(
                "{}: the control-flow check does not know {other:?}; teach it this expression",
                self.name
            ),
        };
        self.memo[handle.index()] = Some(result);
        result
    }

    fn decides(&mut self, condition: Handle<Expression>, what: &str) {
        if self.source(condition).inlinable() {
            self.problems
                .push(format!("{}: {what} decided by uniform values", self.name));
        }
    }

    /// The local variable a pointer expression points into, if any.
    fn local_root(&self, mut pointer: Handle<Expression>) -> Option<usize> {
        loop {
            match &self.function.expressions[pointer] {
                Expression::LocalVariable(local) => return Some(local.index()),
                Expression::Access { base, .. } | Expression::AccessIndex { base, .. } => {
                    pointer = *base
                }
                _ => return None,
            }
        }
    }

    fn block(&mut self, block: &Block) {
        for statement in block.iter() {
            match statement {
                Statement::Block(inner) => self.block(inner),
                Statement::If {
                    condition,
                    accept,
                    reject,
                } => {
                    self.decides(*condition, "an `if`");
                    self.block(accept);
                    self.block(reject);
                }
                Statement::Switch { selector, cases } => {
                    self.decides(*selector, "a `switch`");
                    for case in cases {
                        self.block(&case.body);
                    }
                }
                Statement::Loop {
                    body,
                    continuing,
                    break_if,
                } => {
                    self.block(body);
                    self.block(continuing);
                    if let Some(condition) = break_if {
                        self.decides(*condition, "a loop's `break if`");
                    }
                }
                Statement::Store { pointer, value } => {
                    let value = self.source(*value);
                    if let Some(local) = self.local_root(*pointer) {
                        self.stores[local] = self.stores[local].and(value);
                    }
                }
                Statement::Call {
                    function,
                    arguments,
                    result,
                } => {
                    let passed: Vec<Source> = arguments.iter().map(|&a| self.source(a)).collect();
                    let module = self.module;
                    let callee = &module.functions[*function];
                    let name = callee.name.clone().unwrap_or_default();
                    let (returns, problems) = Flow::new(module, callee, &name, passed).run();
                    self.problems.extend(problems);
                    if let Some(result) = result {
                        self.call_results.insert(*result, returns);
                    }
                }
                Statement::Return { value: Some(value) } => {
                    let value = self.source(*value);
                    self.returns = self.returns.and(value);
                }
                _ => {}
            }
        }
    }
}

/// Every branch and loop exit of every entry point (and what they call) decided by a uniform.
fn uniform_control_flow(source: &str) -> Vec<String> {
    let module = naga::front::wgsl::parse_str(source).unwrap_or_else(|error| {
        panic!(
            "the shader does not parse: {}",
            error.emit_to_string(source)
        )
    });
    let mut problems = Vec::new();
    for entry in &module.entry_points {
        // Builtins and varyings differ per invocation.
        let arguments = vec![Source::VARYING; entry.function.arguments.len()];
        problems.extend(
            Flow::new(&module, &entry.function, &entry.name, arguments)
                .run()
                .1,
        );
    }
    problems
}

#[test]
fn no_branch_or_loop_of_the_scene_shader_depends_on_a_uniform() {
    let problems = uniform_control_flow(SCENE_SHADER);
    assert!(
        problems.is_empty(),
        "lavapipe would recompile the scene shader at every scene (see this file's doc): {problems:?}"
    );
}

/// The check finds control flow decided by uniforms through a local, through a function argument
/// and in a loop bound, and lets pass a `select` on a uniform, a constant loop bound, and branches
/// on varyings or on storage data (even at a uniform index).
#[test]
fn the_check_finds_uniform_control_flow() {
    let source = r#"
        struct Settings { count: u32, threshold: f32 };
        @group(0) @binding(0) var<uniform> settings: Settings;
        @group(0) @binding(1) var<storage, read> data: array<f32>;

        fn sum(n: u32) -> f32 {
            var total = 0.0;
            for (var i = 0u; i < n; i++) {
                total += data[i];
            }
            return total;
        }

        @fragment
        fn main(@builtin(position) p: vec4<f32>) -> @location(0) vec4<f32> {
            var level = settings.threshold;
            if (level > 0.5) {
                level = 1.0;
            }
            let picked = select(0.0, 1.0, settings.threshold > 0.5);
            var fixed = 0.0;
            for (var i = 0u; i < 4u; i++) {
                if (p.x > data[i]) {
                    fixed += 1.0;
                }
            }
            if (data[settings.count] > 0.0) {
                fixed += 1.0;
            }
            return vec4<f32>(level, picked, fixed, sum(settings.count));
        }
    "#;
    let problems = uniform_control_flow(source);
    assert_eq!(
        problems,
        [
            "main: an `if` decided by uniform values",
            "sum: an `if` decided by uniform values",
        ],
        "the `if` on the local, then the loop bound through the argument (naga writes a `for` as a loop \
         that breaks in an `if`), nothing else"
    );
}
