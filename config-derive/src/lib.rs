//! `#[derive(ConfigDocs)]` for the config structs of skild-core: each named field's `///` doc
//! comment becomes a `KeyDoc` of `crate::config::docs`, so `skild config show` prints the doc
//! the code carries instead of a second copy that could drift. A field without a doc comment is
//! a compile error. `#[config_docs(table)]` marks a field that is itself a config table (a
//! `[section]`), whose keys are then listed under it.
//!
//! The generated impl names `crate::config::docs`, so the derive works inside skild-core only.

use proc_macro::TokenStream;
use proc_macro2::TokenStream as TokenStream2;
use quote::quote;
use syn::{parse_macro_input, Attribute, Data, DeriveInput, Expr, ExprLit, Fields, Lit, Meta};

/// Derive `crate::config::docs::ConfigDocs` from the struct's field doc comments.
#[proc_macro_derive(ConfigDocs, attributes(config_docs))]
pub fn derive_config_docs(input: TokenStream) -> TokenStream {
    let input = parse_macro_input!(input as DeriveInput);
    expand(&input)
        .unwrap_or_else(syn::Error::into_compile_error)
        .into()
}

fn expand(input: &DeriveInput) -> syn::Result<TokenStream2> {
    let named = match &input.data {
        Data::Struct(s) => match &s.fields {
            Fields::Named(named) => &named.named,
            _ => return Err(not_a_config(input)),
        },
        _ => return Err(not_a_config(input)),
    };
    let mut keys = Vec::with_capacity(named.len());
    for field in named {
        let ident = field.ident.as_ref().expect("named fields have names");
        let name = ident.to_string();
        let name = name.strip_prefix("r#").unwrap_or(&name).to_string();
        let doc = doc_text(&field.attrs);
        if doc.is_empty() {
            return Err(syn::Error::new_spanned(
                ident,
                format!("config key `{name}` has no doc comment (`skild config show` prints it beside the value)"),
            ));
        }
        let ty = &field.ty;
        let table = if is_table(&field.attrs)? {
            quote!(::core::option::Option::Some(
                <#ty as crate::config::docs::ConfigDocs>::KEYS
            ))
        } else {
            quote!(::core::option::Option::None)
        };
        keys.push(quote! {
            crate::config::docs::KeyDoc { name: #name, doc: #doc, table: #table }
        });
    }
    let ident = &input.ident;
    let (impl_generics, ty_generics, where_clause) = input.generics.split_for_impl();
    Ok(quote! {
        impl #impl_generics crate::config::docs::ConfigDocs for #ident #ty_generics #where_clause {
            const KEYS: &'static [crate::config::docs::KeyDoc] = &[#(#keys),*];
        }
    })
}

fn not_a_config(input: &DeriveInput) -> syn::Error {
    syn::Error::new_spanned(
        &input.ident,
        "ConfigDocs: a config table is a struct with named fields",
    )
}

/// The `///` lines of a field as one paragraph (lines trimmed, joined by spaces).
fn doc_text(attrs: &[Attribute]) -> String {
    let mut words: Vec<String> = Vec::new();
    for attr in attrs.iter().filter(|a| a.path().is_ident("doc")) {
        if let Meta::NameValue(nv) = &attr.meta {
            if let Expr::Lit(ExprLit {
                lit: Lit::Str(s), ..
            }) = &nv.value
            {
                let line = s.value();
                let line = line.trim();
                if !line.is_empty() {
                    words.push(line.to_string());
                }
            }
        }
    }
    words.join(" ")
}

/// Whether the field carries `#[config_docs(table)]`.
fn is_table(attrs: &[Attribute]) -> syn::Result<bool> {
    let mut table = false;
    for attr in attrs.iter().filter(|a| a.path().is_ident("config_docs")) {
        attr.parse_nested_meta(|meta| {
            if meta.path.is_ident("table") {
                table = true;
                Ok(())
            } else {
                Err(meta.error("expected `table`"))
            }
        })?;
    }
    Ok(table)
}
